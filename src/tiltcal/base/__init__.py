"""The ground floor: errors, atomic writes, input files, threads and the dask engine; no tiltcal imports above it."""
