"""Synthetic cameras and 2.5-D targets: the paper's experiment (docs/model.md section 7) and more.

The paper's camera: ``lambda = 8.4 mm``, ``rho = 0``, ``sigma = 4 deg``, ``sx = sy = 0.01 mm``,
CoD ``(320, 240)``, 640x480, ``k1 = 0.0021966``, ``k2 = -1.3001e-05``. Its extrinsics are
``theta = 0.10, phi = 43.31, psi = 0.02 deg``, ``T = (-65.09, -41.04, 102.2) mm``; with the
convention ``S = Rz(psi) Ry(phi) Rx(theta)`` they would leave the target 30-64 mm from the lens,
so, as docs/model.md section 7 explains, tiltcal uses ``phi = -43.31 deg`` (target 120-250 mm away).

The target (our choice; the paper states none): a board of 21 x 21 corners, 5 mm pitch, moved
along its normal to the five depths ``Z = -20, -10, 0, 10, 20 mm``, its centre on the optic axis
at ``Z = 0``. Points that fall outside the 640x480 image are dropped (about 2,000 remain).
It covers the full image height and about 60 % of its width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Intrinsics, Pose, project
from .rotations import euler_to_matrix, matrix_to_rodrigues, rot_z

__all__ = [
    "PAPER_IMAGE_SIZE",
    "PAPER_DEPTHS_MM",
    "Dataset",
    "paper_camera",
    "paper_pose",
    "board_points",
    "simulate_view",
    "paper_dataset",
    "look_at_pose",
    "multiview_dataset",
    "planar_dataset",
    "random_camera",
    "truth_dict",
]

PAPER_IMAGE_SIZE = (640, 480)
PAPER_DEPTHS_MM = (-20.0, -10.0, 0.0, 10.0, 20.0)


@dataclass(frozen=True)
class Dataset:
    """Points of a calibration: world ``(N, 3)`` mm, pixels ``(N, 2)``, view index ``(N,)``."""

    points_w: np.ndarray
    pixels: np.ndarray
    view: np.ndarray
    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    image_size: tuple[int, int]


def paper_camera() -> Intrinsics:
    """The synthetic camera of the paper's Sec. VI-A."""
    return Intrinsics(8.4, (320.0, 240.0), 0.0021966, -1.3001e-05, 0.0, np.radians(4.0), (0.01, 0.01))


def paper_pose() -> Pose:
    """The paper's extrinsics with ``phi = -43.31 deg`` (see the module docstring)."""
    s = euler_to_matrix(*np.radians([0.10, -43.31, 0.02]))
    return Pose.from_arrays(matrix_to_rodrigues(s), [-65.09, -41.04, 102.2])


def board_points(corners: int = 21, pitch_mm: float = 5.0, depths_mm=PAPER_DEPTHS_MM, origin_mm=(0.0, 0.0)):
    """A 2.5-D target: a ``corners x corners`` grid at each depth, ``(N, 3)`` mm."""
    g = np.arange(corners) * pitch_mm
    x, y = np.meshgrid(g, g)
    plane = np.column_stack([x.ravel() + origin_mm[0], y.ravel() + origin_mm[1]])
    return np.vstack([np.column_stack([plane, np.full(len(plane), z)]) for z in depths_mm])


def _board_centred_on_axis(pose: Pose, corners: int, pitch_mm: float, depth_mm: float) -> tuple[float, float]:
    """Board origin so that its centre lies where the optic axis meets the plane ``Z = depth``."""
    s = pose.matrix
    centre = -s.T @ np.asarray(pose.tvec_mm)
    axis = s.T @ np.array([0.0, 0.0, 1.0])
    p = centre + (depth_mm - centre[2]) / axis[2] * axis
    half = 0.5 * (corners - 1) * pitch_mm
    return float(p[0] - half), float(p[1] - half)


def simulate_view(intr, pose, points_w, image_size, noise_px, rng):
    """Project, add Gaussian pixel noise, keep the points a detector would report.

    A point is kept when its true pixel lies at least ``4 noise_px`` inside the image, so that the
    noise is not truncated by the border (a detector needs a margin around a corner too), and its
    noisy pixel lies in the image (``calibrate`` refuses a pixel outside as an input error).
    """
    pix = project(intr, pose, points_w)
    w, h = image_size
    inside = lambda p, m: (p[:, 0] >= m) & (p[:, 0] <= w - 1 - m) & (p[:, 1] >= m) & (p[:, 1] <= h - 1 - m)  # noqa: E731
    keep = inside(pix, 4.0 * noise_px) & (pose.to_lens(points_w)[:, 2] > 0)
    pix = pix[keep] + rng.normal(0.0, noise_px, size=(int(keep.sum()), 2)) if noise_px else pix[keep]
    seen = inside(pix, 0.0)
    return points_w[keep][seen], pix[seen]


def paper_dataset(noise_px: float = 0.1, seed: int = 0, intrinsics: Intrinsics | None = None) -> Dataset:
    """The paper's single 2.5-D view (docs/model.md section 7) with Gaussian noise of ``noise_px``."""
    rng = np.random.default_rng(seed)
    intr = intrinsics or paper_camera()
    pose = paper_pose()
    origin = _board_centred_on_axis(pose, 21, 5.0, 0.0)
    pw, pix = simulate_view(intr, pose, board_points(21, 5.0, PAPER_DEPTHS_MM, origin), PAPER_IMAGE_SIZE, noise_px, rng)
    return Dataset(pw, pix, np.zeros(len(pw), int), intr, (pose,), PAPER_IMAGE_SIZE)


def look_at_pose(camera_centre_mm, target_mm, roll_rad: float = 0.0) -> Pose:
    """Pose of a camera at ``camera_centre_mm`` whose optic axis passes through ``target_mm``."""
    c, t = np.asarray(camera_centre_mm, float), np.asarray(target_mm, float)
    z = (t - c) / np.linalg.norm(t - c)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    s = rot_z(roll_rad) @ np.vstack([x, y, z])
    return Pose.from_arrays(matrix_to_rodrigues(s), -s @ c)


def multiview_dataset(
    intr: Intrinsics,
    n_views: int = 11,
    noise_px: float = 0.1,
    seed: int = 0,
    corners: int = 21,
    pitch_mm: float = 5.0,
    depths_mm=(0.0, 15.0, 30.0, 45.0),
    distance_mm: float = 200.0,
    image_size=(640, 480),
    max_angle_deg: float = 35.0,
) -> Dataset:
    """Several placements of the camera in front of one 2.5-D target (the paper's real set-up).

    The board (``corners`` x ``corners``, ``pitch_mm``) is moved away from the camera to the
    depths ``depths_mm``; each camera looks at the board centre from a random direction within
    ``max_angle_deg`` of the board normal, at ``distance_mm`` to the nearest plane, with a random roll.
    """
    rng = np.random.default_rng(seed)
    pw_all = board_points(corners, pitch_mm, depths_mm)
    half = 0.5 * (corners - 1) * pitch_mm
    target = np.array([half, half, np.mean(depths_mm)])
    distance = distance_mm + target[2]
    return _capture(intr, pw_all, target, distance, n_views, max_angle_deg, 0.3, noise_px, image_size, rng)


def _capture(intr, target_points, centre, distance, n_views, max_angle_deg, max_roll, noise_px, image_size, rng):
    """Views of ``target_points`` from ``distance`` to ``centre``, 5 to ``max_angle_deg`` off the -Z axis.

    Each view: a random direction and a roll within ``max_roll`` rad (drawn in that order), then
    :func:`simulate_view`; ``rng`` is used in the same order by every caller.
    """
    pts, pixs, views, poses = [], [], [], []
    for v in range(n_views):
        ang = np.radians(rng.uniform(5.0, max_angle_deg))
        az = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), -np.cos(ang)])
        pose = look_at_pose(centre + distance * direction, centre, rng.uniform(-max_roll, max_roll))
        pw, pix = simulate_view(intr, pose, target_points, image_size, noise_px, rng)
        pts.append(pw)
        pixs.append(pix)
        views.append(np.full(len(pw), v))
        poses.append(pose)
    return Dataset(np.vstack(pts), np.vstack(pixs), np.concatenate(views), intr, tuple(poses), tuple(image_size))


def planar_dataset(
    intr: Intrinsics,
    n_views: int = 12,
    noise_px: float = 0.1,
    seed: int = 0,
    corners: tuple[int, int] = (9, 6),
    pitch_mm: float = 25.0,
    image_size=(640, 480),
    max_angle_deg: float = 40.0,
) -> Dataset:
    """The usual checkerboard capture: one flat board (``corners`` inner corners) in ``n_views`` poses.

    Each camera looks at the board centre from a random direction 5 to ``max_angle_deg`` off its
    normal, with a random roll, from the distance at which the board spans 70 % of the sensor width;
    corners outside the image are dropped (:func:`simulate_view`).
    """
    rng = np.random.default_rng(seed)
    nx, ny = corners
    gx, gy = np.meshgrid(np.arange(nx) * pitch_mm, np.arange(ny) * pitch_mm)
    board = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    centre = np.array([0.5 * (nx - 1) * pitch_mm, 0.5 * (ny - 1) * pitch_mm, 0.0])
    width_mm = image_size[0] * intr.pixel_size_mm[0]
    distance = intr.focal_length_mm * (nx - 1) * pitch_mm / (0.7 * width_mm)
    return _capture(intr, board, centre, distance, n_views, max_angle_deg, 0.5, noise_px, image_size, rng)


def random_camera(rng: np.random.Generator, max_tilt_deg: float = 15.0, pixel_size_mm=(0.01, 0.01)) -> Intrinsics:
    """A random tilted camera around the paper's: tilt up to ``max_tilt_deg`` on each axis."""
    lam = rng.uniform(6.0, 12.0)
    return Intrinsics(
        lam,
        (320.0 + rng.uniform(-20, 20), 240.0 + rng.uniform(-20, 20)),
        rng.uniform(-1, 1) * 3e-3,
        rng.uniform(-1, 1) * 2e-5,
        np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg)),
        np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg)),
        pixel_size_mm,
    )


def truth_dict(intrinsics: Intrinsics, image_size, poses=(), view_ids=(), **extra) -> dict:
    """The true camera in the calibration JSON's key names (``simulate --truth``, ``truth.json``).

    The intrinsic keys, ``pixel_size_mm``, ``image_size``, ``views`` (``id``, ``rvec``, ``tvec_mm`` of
    each pose, when ``poses`` are given), then ``extra`` keys as given (the noise, the board...).
    """
    from .calibration_file import intrinsics_to_dict

    doc = intrinsics_to_dict(intrinsics)
    doc["pixel_size_mm"] = [float(s) for s in intrinsics.pixel_size_mm]
    doc["image_size"] = [int(s) for s in image_size]
    if poses:
        doc["views"] = [
            {"id": str(i), "rvec": [float(t) for t in p.rvec], "tvec_mm": [float(t) for t in p.tvec_mm]}
            for i, p in zip(view_ids, poses)
        ]
    doc.update(extra)
    return doc
