"""Synthetic checkerboard images through the tilted-sensor model.

Every output pixel is supersampled (``supersample^2`` rays per pixel); each ray is found by the
exact back-projection (:func:`tiltcal.camera.pixels_to_normalized`), intersected with the board
plane, and shaded by the checker it hits. Then lens blur (Gaussian, ``blur_px``), sensor noise
(Gaussian, ``noise_gray`` grey levels) and 8-bit quantisation. The board has
``cols x rows`` inner corners (OpenCV's convention: ``9x6`` has 10 x 7 squares), square ``square_mm``,
a white margin of one square, on a grey background.

Corner ``(i, j)`` (``i`` along a row, ``0 <= i < cols``) is the world point ``(i s, j s, z)``:
the board lies in the world plane ``Z = z``, so a 2.5-D capture moves it along its normal by ``z``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Intrinsics, Pose, pixels_to_normalized

__all__ = ["Board", "render_board", "board_corners", "board_corners_xy", "Shot", "capture", "write_image"]


@dataclass(frozen=True)
class Board:
    cols: int  # inner corners along a row
    rows: int
    square_mm: float

    def corners(self, z_mm: float = 0.0) -> np.ndarray:
        return board_corners(self, z_mm)


def board_corners_xy(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """Board coordinates ``(i s, j s)`` of the inner corners, row by row (OpenCV's order)."""
    j, i = np.mgrid[0 : board[1], 0 : board[0]]
    return np.column_stack([i.ravel(), j.ravel()]) * float(square_mm)


def board_corners(board: Board, z_mm: float = 0.0) -> np.ndarray:
    """World points of the inner corners, row by row: ``(i s, j s, z)``, ``(cols * rows, 3)``."""
    xy = board_corners_xy((board.cols, board.rows), board.square_mm)
    return np.column_stack([xy, np.full(len(xy), float(z_mm))])


def render_board(
    intr: Intrinsics,
    pose: Pose,
    board: Board,
    image_size: tuple[int, int],
    z_mm: float = 0.0,
    supersample: int = 3,
    blur_px: float = 0.6,
    noise_gray: float = 1.5,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """A ``uint8`` image (H x W) of the board seen by the camera."""
    w, h = image_size
    ss = int(supersample)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(w)[:, None] + offs[None, :]).ravel()
    v = (np.arange(h)[:, None] + offs[None, :]).ravel()
    uu, vv = np.meshgrid(u, v)
    n = pixels_to_normalized(intr, np.column_stack([uu.ravel(), vv.ravel()]))
    s_mat = pose.matrix
    centre = -s_mat.T @ np.asarray(pose.tvec_mm)
    d = np.column_stack([n, np.ones(len(n))]) @ s_mat  # ray directions in the world (rows: S^T (n, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_mm - centre[2]) / d[:, 2]
    x = centre[0] + t * d[:, 0]
    y = centre[1] + t * d[:, 1]
    sq = board.square_mm
    a, b = np.floor(x / sq), np.floor(y / sq)
    on_checker = (a >= -1) & (a < board.cols) & (b >= -1) & (b < board.rows) & (t > 0)
    on_board = (x >= -2 * sq) & (x < (board.cols + 1) * sq) & (y >= -2 * sq) & (y < (board.rows + 1) * sq) & (t > 0)
    black = ((a + b) % 2 == 0) & on_checker
    img = np.where(on_board, np.where(black, 0.08, 0.92), 0.45)
    img = np.where(np.isfinite(x), img, 0.45).reshape(h * ss, w * ss)
    img = img.reshape(h, ss, w, ss).mean(axis=(1, 3))
    if blur_px > 0:
        import cv2

        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    rng = rng or np.random.default_rng(0)
    img = img * 255.0 + rng.normal(0.0, noise_gray, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Shot:
    """One rendered image of a capture: its view label, board depth and the true pose."""

    name: str
    view: str
    z_mm: float
    pose: Pose
    image: np.ndarray


def capture(
    intr: Intrinsics,
    board: Board,
    image_size: tuple[int, int] = (640, 480),
    kind: str = "planar",
    n_views: int = 8,
    depths_mm=(0.0, 15.0, 30.0, 45.0),
    distance_mm: float = 220.0,
    max_angle_deg: float = 35.0,
    seed: int = 0,
    **render_kw,
) -> list[Shot]:
    """Images of a calibration capture with known truth.

    ``kind="planar"``: the board in ``n_views`` poses (each image its own view, ``z = 0``), tilted
    up to ``max_angle_deg`` towards the camera. ``kind="2.5d"``: ``n_views`` camera placements, the
    board moved along its normal to each of ``depths_mm`` (one image per placement and depth).
    """
    from .simulate import look_at_pose

    rng = np.random.default_rng(seed)
    centre = np.array([(board.cols - 1) / 2 * board.square_mm, (board.rows - 1) / 2 * board.square_mm, 0.0])
    shots = []
    for v in range(n_views):
        ang = np.radians(rng.uniform(10.0, max_angle_deg))
        az = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), -np.cos(ang)])
        pose = look_at_pose(centre + distance_mm * direction, centre, rng.uniform(-0.3, 0.3))
        for z in depths_mm if kind == "2.5d" else (0.0,):
            img = render_board(intr, pose, board, image_size, z_mm=z, rng=rng, **render_kw)
            name = f"view{v:02d}_z{z:+06.1f}.png" if kind == "2.5d" else f"view{v:02d}.png"
            shots.append(Shot(name, f"view{v:02d}", float(z), pose, img))
    return shots


def write_image(path, image: np.ndarray) -> None:
    """Write an image atomically; the format follows ``path``'s extension (``cv2.imwrite``).

    Nothing reaches stderr but tiltcal's own messages (OpenCV's log and libpng's warnings are muted).

    Raises
    ------
    OSError
        Naming ``path``: it has no extension, OpenCV writes no images of that extension, or the
        writer failed (a depth or channel count the format does not hold, a full disk...).
    """
    import errno
    from pathlib import Path

    from .atomic import write_with
    from .detect import muted_stderr, quiet_cv2

    cv2 = quiet_cv2()
    suffix = Path(path).suffix
    if not suffix:
        raise OSError(errno.EINVAL, "an image file name needs an extension (.png, .jpg, ...)", str(path))
    if not cv2.haveImageWriter(f"image{suffix}"):
        raise OSError(errno.EINVAL, f"OpenCV writes no {suffix} images", str(path))

    def write(tmp: str) -> None:
        try:
            with muted_stderr():
                ok = cv2.imwrite(tmp, image)
        except cv2.error:
            ok = False
        if not ok:
            raise OSError(errno.EIO, "cannot write the image")

    write_with(path, write)
