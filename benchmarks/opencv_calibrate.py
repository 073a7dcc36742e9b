"""The reference process: OpenCV calibrateCamera(CALIB_TILTED_MODEL) on a tiltcal points CSV.

Same model as tiltcal (k1, k2, tauX, tauY; fx/fy ratio fixed by the pixel pitch), started from a
nominal guess (the lens' nominal focal length, the image centre, no distortion), as OpenCV needs
for a non-planar target. Usage: ``python opencv_calibrate.py POINTS.csv SX SY W H NOMINAL_F_MM``.
"""

import sys

import cv2
import numpy as np

FLAGS = (
    cv2.CALIB_TILTED_MODEL
    | cv2.CALIB_USE_INTRINSIC_GUESS
    | cv2.CALIB_ZERO_TANGENT_DIST
    | cv2.CALIB_FIX_K3
    | cv2.CALIB_FIX_S1_S2_S3_S4
    | cv2.CALIB_FIX_ASPECT_RATIO
)


def nominal_camera(sx, sy, w, h, f_mm):
    return np.array([[f_mm / sx, 0, (w - 1) / 2], [0, f_mm / sy, (h - 1) / 2], [0, 0, 1.0]])


def opencv_calibrate(points_w, pixels, view, sx, sy, w, h, f_mm):
    obj = [points_w[view == v].astype(np.float32) for v in np.unique(view)]
    img = [pixels[view == v].astype(np.float32) for v in np.unique(view)]
    return cv2.calibrateCamera(obj, img, (w, h), nominal_camera(sx, sy, w, h, f_mm), np.zeros(14), flags=FLAGS)


def main(argv):
    path, sx, sy, w, h, f_mm = argv[0], *map(float, argv[1:3]), *map(int, argv[3:5]), float(argv[5])
    raw = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    _, view = np.unique(raw["view"], return_inverse=True)
    pw = np.column_stack([raw["X"], raw["Y"], raw["Z"]]).astype(float)
    pix = np.column_stack([raw["u"], raw["v"]]).astype(float)
    rms, k, d, *_ = opencv_calibrate(pw, pix, view, sx, sy, w, h, f_mm)
    print(f"rms {rms:.5f} fx {k[0, 0]:.4f} cx {k[0, 2]:.4f} cy {k[1, 2]:.4f}")


if __name__ == "__main__":
    main(sys.argv[1:])
