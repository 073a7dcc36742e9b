"""Undistortion: to a frontal, distortion-free pinhole camera with the same focal length.

The target camera has ``fx = lambda / sx``, ``fy = lambda / sy`` and its principal point at the
centre of distortion: the image the lens would form on a frontal sensor without radial
distortion. Points go through the exact inverse of the model (:func:`tiltcal.model.camera.pixels_to_normalized`),
images through the forward model (each output pixel looks up its source), so neither needs
OpenCV's fixed-point ``undistortPoints``, which does not converge for strong tilts and distortion
(opencv/opencv#27916).

Files (``tiltcal undistort``): each image is written under its own name into the output folder.
:func:`output_paths` refuses, before anything is read or written, a folder where an output would
replace an input (an image in its own folder, the camera file) and two images of one name (their
outputs would be one file); :func:`read_source` says in one line why an image is skipped.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import file_identities, same_file_in
from tiltcal.base.errors import InputError
from tiltcal.images.image_files import header_size, read_image
from tiltcal.model.camera import Intrinsics, pixels_to_normalized, project_lens

__all__ = [
    "pinhole_matrix",
    "undistort_points",
    "distort_points",
    "undistortion_maps",
    "undistort_image",
    "output_paths",
    "read_source",
]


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
    import cv2  # deferred: start-up time

    return cv2.remap(image, maps[0], maps[1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def output_paths(
    images: Sequence[str | os.PathLike], folder: str | os.PathLike, camera: str | os.PathLike | None = None
) -> list[Path]:
    """``folder / name`` for each image, checked before anything is read or written.

    Parameters
    ----------
    images : sequence of str or os.PathLike
        The images to undistort.
    folder : str or os.PathLike
        The output folder (it need not exist yet).
    camera : str or os.PathLike, optional
        The calibration file, an input too.

    Returns
    -------
    list of Path
        The output of each image, in order.

    Raises
    ------
    InputError
        When an output would be one of the inputs (the same file, through links too: writing it
        would destroy the original), or when two images share a file name (refused rather than
        renamed: an output's name is always its image's).
    """
    targets = [Path(folder) / Path(i).name for i in images]
    inputs = {k: p for p in [*images, *([camera] if camera is not None else [])] for k in file_identities(p)}
    first: dict[Path, str | os.PathLike] = {}
    for image, target in zip(images, targets):
        if target in first:
            raise InputError(
                f"{first[target]} and {image} would both be written to {target}; undistort them into separate folders"
            )
        first[target] = image
        source = same_file_in(target, inputs)
        if source is not None:
            raise InputError(f"{target}: would replace the input {source}; choose another --output")
    return targets


def read_source(path: str | os.PathLike, image_size: tuple[int, int]) -> np.ndarray | str:
    """An image as stored (any depth and channels), or the one-line reason it cannot be undistorted.

    The reasons: ``"no such file"``, ``"not a readable image"``, ``"W1xH1, but the camera is WxH"``.
    A PNG or JPEG of the wrong size is refused from its header, before it is decoded.
    """
    want = (int(image_size[0]), int(image_size[1]))
    if not Path(path).exists():
        return "no such file"
    size = header_size(path)
    if size is not None and size != want:
        return _other_size(size, want)
    img = read_image(path, unchanged=True)
    if img is None:
        return "not a readable image"
    if (img.shape[1], img.shape[0]) != want:
        return _other_size((img.shape[1], img.shape[0]), want)
    return img


def _other_size(size: tuple[int, int], want: tuple[int, int]) -> str:
    return f"{size[0]}x{size[1]}, but the camera is {want[0]}x{want[1]}"
