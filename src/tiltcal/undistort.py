"""Undistortion: to a frontal, distortion-free pinhole camera with the same focal length.

The target camera has ``fx = lambda / sx``, ``fy = lambda / sy`` and its principal point at the
centre of distortion: the image the lens would form on a frontal sensor without radial
distortion. Points go through the exact inverse of the model (:func:`tiltcal.camera.pixels_to_normalized`),
images through the forward model (each output pixel looks up its source), so neither needs
OpenCV's fixed-point ``undistortPoints``, which does not converge for strong tilts and distortion
(opencv/opencv#27916).
"""

from __future__ import annotations

import numpy as np

from .camera import Intrinsics, pixels_to_normalized, project_lens

__all__ = ["pinhole_matrix", "undistort_points", "distort_points", "undistortion_maps", "undistort_image"]


def pinhole_matrix(intr: Intrinsics) -> np.ndarray:
    """The target camera: ``[[lambda/sx, 0, u0], [0, lambda/sy, v0], [0, 0, 1]]``."""
    sx, sy = intr.pixel_size_mm
    return np.array(
        [
            [intr.focal_length_mm / sx, 0.0, intr.cod_px[0]],
            [0.0, intr.focal_length_mm / sy, intr.cod_px[1]],
            [0.0, 0.0, 1.0],
        ]
    )


def undistort_points(intr: Intrinsics, pixels: np.ndarray) -> np.ndarray:
    """Measured pixels ``(N, 2)`` to the frontal pinhole camera's pixels (NaN beyond the model's reach)."""
    k = pinhole_matrix(intr)
    n = pixels_to_normalized(intr, np.asarray(pixels, float))
    return n * np.diag(k)[:2] + k[:2, 2]


def distort_points(intr: Intrinsics, pinhole_pixels: np.ndarray) -> np.ndarray:
    """Inverse of :func:`undistort_points`: the frontal pinhole's pixels to the camera's pixels."""
    k = pinhole_matrix(intr)
    n = (np.asarray(pinhole_pixels, float) - k[:2, 2]) / np.diag(k)[:2]
    return project_lens(intr, np.column_stack([n, np.ones(len(n))]))


def undistortion_maps(intr: Intrinsics, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps (float32, H x W): for every output pixel, where to read the input."""
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    src = distort_points(intr, np.column_stack([u.ravel(), v.ravel()]))
    return src[:, 0].reshape(h, w).astype(np.float32), src[:, 1].reshape(h, w).astype(np.float32)


def undistort_image(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Resample ``image`` with :func:`undistortion_maps` (bilinear, black outside)."""
    import cv2

    return cv2.remap(image, maps[0], maps[1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
