"""Laser triangulation: the light sheet fitted with the camera, profiles measured, the lines' residuals."""
