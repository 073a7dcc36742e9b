"""Undistortion: to a frontal, distortion-free pinhole camera.

The default target camera has ``fx = lambda / sx``, ``fy = lambda / sy`` and its principal point at the centre
of distortion: the image the lens would form on a frontal sensor without radial distortion.
:func:`new_camera_matrix` chooses another, as OpenCV's ``getOptimalNewCameraMatrix``: a free scaling ``alpha``
between 0 (only valid pixels, no black border) and 1 (every input pixel kept), for any output size. Points go
through the exact inverse of the model (:func:`tiltcal.model.camera.pixels_to_normalized`), images through the
forward model (each output pixel looks up its source), so neither needs OpenCV's fixed-point
``undistortPoints``, which does not converge for strong tilts and distortion (opencv/opencv#27916).

Files (``tiltcal undistort``): each image is written under its own name into the output folder, and beside
them ``camera_matrix.yml``, their pinhole camera (:mod:`tiltcal.formats.export`). :func:`output_paths`
refuses, before anything is read or written, a folder where an output would replace an input (an image in its
own folder, the camera file) and two images of one name (their outputs would be one file); :func:`read_source`
says in one line why an image is skipped.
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
    "new_camera_matrix",
    "output_camera",
    "check_output_size",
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


def distort_points(
    intr: Intrinsics, pinhole_pixels: np.ndarray, camera_matrix: np.ndarray | None = None
) -> np.ndarray:
    """Inverse of :func:`undistort_points`: the frontal pinhole's pixels to the camera's pixels.

    ``camera_matrix`` (3 x 3) is the pinhole camera's, :func:`pinhole_matrix` by default.
    """
    k = pinhole_matrix(intr) if camera_matrix is None else np.asarray(camera_matrix, float)
    n = (np.asarray(pinhole_pixels, float) - k[:2, 2]) / np.diag(k)[:2]
    return project_lens(intr, np.column_stack([n, np.ones(len(n))]))


BORDER_SAMPLES = 64  # points per side of the image whose rays bound the undistorted image
MAP_STRIP_PIXELS = 1 << 20  # output pixels whose source is computed at once (about 100 MB of float64 work)
MAX_OUTPUT_SIDE = 32767  # cv2.remap: each side of its output under SHRT_MAX
MAX_OUTPUT_PIXELS = 250_000_000  # as tiltcal detect's largest image: 2 GB of maps


def new_camera_matrix(
    intr: Intrinsics,
    image_size: tuple[int, int],
    alpha: float,
    new_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """The pinhole camera (3 x 3) whose image of ``new_size`` px holds the undistorted image as ``alpha`` says.

    As OpenCV's ``getOptimalNewCameraMatrix``: the rays of ``BORDER_SAMPLES`` points along each side of
    the ``image_size`` image bound two rectangles of the frontal plane, the largest one inside every
    side (``alpha = 0``: every output pixel sees the input, no black border) and the smallest one
    around them all (``alpha = 1``: every input pixel is in the output); the focal lengths and the
    principal point are interpolated linearly between the two cameras that map each rectangle onto
    the ``new_size`` image (default ``image_size``), edge to edge (the sides' points are the pixels'
    outer edges, ``-0.5`` and ``W - 0.5``). Square pixels' aspect is kept only as far as the
    two rectangles' shapes allow, as OpenCV's.

    Raises
    ------
    InputError
        If the model cannot be inverted at the image's border (a lens model folding over inside the
        image), or ``alpha`` is outside [0, 1].
    """
    if not 0.0 <= alpha <= 1.0:
        raise InputError(f"alpha {alpha!r} must lie in [0, 1]")
    w, h = image_size
    nw, nh = new_size or image_size
    s = np.linspace(0.0, 1.0, BORDER_SAMPLES)
    sides = [  # left, right, top, bottom; pixel centres at integers
        np.column_stack([np.full_like(s, -0.5), s * h - 0.5]),
        np.column_stack([np.full_like(s, w - 0.5), s * h - 0.5]),
        np.column_stack([s * w - 0.5, np.full_like(s, -0.5)]),
        np.column_stack([s * w - 0.5, np.full_like(s, h - 0.5)]),
    ]
    left, right, top, bottom = (pixels_to_normalized(intr, side) for side in sides)
    if not all(np.isfinite(side).all() for side in (left, right, top, bottom)):
        raise InputError("the lens model cannot be inverted at the image's border: no undistorted image size")
    every = np.vstack([left, right, top, bottom])
    outer = (every[:, 0].min(), every[:, 0].max(), every[:, 1].min(), every[:, 1].max())
    inner = (left[:, 0].max(), right[:, 0].min(), top[:, 1].max(), bottom[:, 1].min())
    # a border that folds over (an extreme tilt): no rectangle lies inside it, and alpha 0 would mirror the image
    in_order = [np.all(np.diff(side[:, k]) > 0) for side, k in ((left, 1), (right, 1), (top, 0), (bottom, 0))]
    if alpha < 1.0 and not (all(in_order) and inner[1] > inner[0] and inner[3] > inner[2]):
        raise InputError(
            "no rectangle of the undistorted image lies inside the image's border (the tilt or distortion folds "
            "it): --alpha 1 keeps every pixel, or leave --alpha out for the default camera"
        )

    def fit(x0, x1, y0, y1):  # the camera mapping [x0, x1] x [y0, y1] onto the output's pixel edges
        fx, fy = nw / (x1 - x0), nh / (y1 - y0)
        return np.array([fx, fy, -0.5 - x0 * fx, -0.5 - y0 * fy])

    f = (1.0 - alpha) * fit(*inner) + alpha * fit(*outer)
    return np.array([[f[0], 0.0, f[2]], [0.0, f[1], f[3]], [0.0, 0.0, 1.0]])


def output_camera(
    intr: Intrinsics,
    image_size: tuple[int, int],
    alpha: float | None = None,
    new_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """The pinhole camera (3 x 3) of ``tiltcal undistort``'s images.

    With ``alpha``, :func:`new_camera_matrix`. Without it, :func:`pinhole_matrix` (the same focal
    length, the principal point at the centre of distortion), its principal point moved by half the
    difference of ``new_size`` and ``image_size``: a larger image shows more around the same centre,
    a smaller one crops it.
    """
    if alpha is not None:
        return new_camera_matrix(intr, image_size, alpha, new_size)
    k = pinhole_matrix(intr)
    if new_size is not None:
        k[:2, 2] += (np.asarray(new_size, float) - np.asarray(image_size, float)) / 2.0
    return k


def undistortion_maps(
    intr: Intrinsics,
    image_size: tuple[int, int],
    camera_matrix: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps (float32, H x W of ``image_size``, the output's): where each output pixel reads the input.

    ``camera_matrix`` is the output's pinhole camera (:func:`new_camera_matrix`), :func:`pinhole_matrix`
    by default.
    """
    w, h = image_size
    map_u, map_v = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    rows = max(1, MAP_STRIP_PIXELS // w)  # in strips: the float64 work stays small for any image size
    u = np.arange(w, dtype=float)
    for r0 in range(0, h, rows):
        vv, uu = np.meshgrid(np.arange(r0, min(h, r0 + rows), dtype=float), u, indexing="ij")
        src = distort_points(intr, np.column_stack([uu.ravel(), vv.ravel()]), camera_matrix)
        map_u[r0 : r0 + rows] = src[:, 0].reshape(-1, w)
        map_v[r0 : r0 + rows] = src[:, 1].reshape(-1, w)
    return map_u, map_v


def check_output_size(size: tuple[int, int]) -> None:
    """Refuse an undistorted image size that ``cv2.remap`` cannot make or memory cannot hold.

    Raises
    ------
    InputError
        A side of ``MAX_OUTPUT_SIDE`` px or more (OpenCV's ``remap`` limit, ``SHRT_MAX``), or more than
        ``MAX_OUTPUT_PIXELS`` (the maps take 8 bytes per pixel, the image its own).
    """
    w, h = (int(s) for s in size)
    if max(w, h) >= MAX_OUTPUT_SIDE:
        raise InputError(f"--size {w} {h}: OpenCV's remap makes images of sides under {MAX_OUTPUT_SIDE} px only")
    if w * h > MAX_OUTPUT_PIXELS:
        raise InputError(
            f"--size {w} {h}: {w * h / 1e6:.0f} megapixels, more than {MAX_OUTPUT_PIXELS / 1e6:.0f} (the maps alone "
            f"would take {8 * w * h / 2**30:.1f} GiB)"
        )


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
