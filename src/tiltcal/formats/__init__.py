"""File formats, one owner each: points CSV, calibration JSON, OpenCV files, laser files, vendored data sets."""
