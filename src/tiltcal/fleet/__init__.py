"""Fleets: many cameras calibrated in one batch, locally or on a dask cluster."""
