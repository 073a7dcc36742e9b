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

from tiltcal.base.progress import Progress
from tiltcal.formats.calibration_file import intrinsics_to_dict
from tiltcal.images.targets import Target
from tiltcal.laser.sheet import Sheet
from tiltcal.model.camera import Intrinsics, Pose, look_at_pose, project
from tiltcal.model.rotations import euler_to_matrix, matrix_to_rodrigues, rodrigues, rot_z
from tiltcal.sim.render import render_laser_line, render_target

__all__ = [
    "PAPER_IMAGE_SIZE",
    "PAPER_DEPTHS_MM",
    "Dataset",
    "paper_camera",
    "paper_pose",
    "board_points",
    "visible_pixels",
    "simulate_view",
    "paper_dataset",

    "multiview_dataset",
    "planar_dataset",
    "random_camera",
    "truth_dict",
    "scheimpflug_camera",
    "profile_sheet",
    "LaserScene",
    "board_line",
    "laser_scene",
    "laser_truth",
    "render_laser_scene",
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


def visible_pixels(intr, pose, points_w, image_size, noise_px, rng) -> np.ndarray:
    """The noisy pixels ``(N, 2)`` a detector would report of points ``(N, 3)`` mm, NaN rows for the others.

    A point is seen when it is in front of the lens, its true pixel lies at least ``4 noise_px``
    inside the image, so that the noise is not truncated by the border (a detector needs a margin
    around a corner too), and its noisy pixel lies in the image (``calibrate`` refuses a pixel
    outside as an input error). Gaussian noise of ``noise_px`` per coordinate is drawn from ``rng``
    for the first two kinds only, in order.
    """
    pix = project(intr, pose, points_w)
    w, h = image_size
    inside = lambda p, m: (p[:, 0] >= m) & (p[:, 0] <= w - 1 - m) & (p[:, 1] >= m) & (p[:, 1] <= h - 1 - m)  # noqa: E731
    keep = inside(pix, 4.0 * noise_px) & (pose.to_lens(points_w)[:, 2] > 0)
    if noise_px:
        pix[keep] += rng.normal(0.0, noise_px, size=(int(keep.sum()), 2))
    pix[~(keep & inside(pix, 0.0))] = np.nan
    return pix


def simulate_view(intr, pose, points_w, image_size, noise_px, rng):
    """Project, add Gaussian pixel noise, keep the points a detector would report (:func:`visible_pixels`)."""
    pix = visible_pixels(intr, pose, points_w, image_size, noise_px, rng)
    seen = np.isfinite(pix[:, 0])
    return points_w[seen], pix[seen]


def paper_dataset(noise_px: float = 0.1, seed: int = 0, intrinsics: Intrinsics | None = None) -> Dataset:
    """The paper's single 2.5-D view (docs/model.md section 7) with Gaussian noise of ``noise_px``."""
    rng = np.random.default_rng(seed)
    intr = intrinsics or paper_camera()
    pose = paper_pose()
    origin = _board_centred_on_axis(pose, 21, 5.0, 0.0)
    pw, pix = simulate_view(intr, pose, board_points(21, 5.0, PAPER_DEPTHS_MM, origin), PAPER_IMAGE_SIZE, noise_px, rng)
    return Dataset(pw, pix, np.zeros(len(pw), int), intr, (pose,), PAPER_IMAGE_SIZE)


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


# --- a laser profile sensor (docs/model.md section 10) -----------------------------------------------


def scheimpflug_camera() -> Intrinsics:
    """A profile sensor's camera: 12 mm lens, 10 um pixels, 640x480, the sensor tilted 5 deg (Scheimpflug).

    The centre is off the image centre by (6, -4) px, and the lens has a mild barrel (``k1 = -1e-3 mm^-2``,
    1.6 % at the image corner).
    """
    return Intrinsics(12.0, (326.0, 236.0), -1e-3, 0.0, np.radians(5.0), np.radians(0.5), (0.01, 0.01))


def profile_sheet(triangulation_deg: float = 30.0, working_distance_mm: float = 200.0):
    """The laser sheet of :func:`laser_scene`: through ``(0, 0, working_distance_mm)`` on the optic axis,
    containing the camera's x axis (the line runs along the image rows), ``triangulation_deg`` from the
    optic axis. Returns a :class:`~tiltcal.laser.sheet.Sheet`."""
    a = np.radians(triangulation_deg)
    n = np.array([0.0, -np.cos(a), np.sin(a)])
    return Sheet(tuple(n), float(n[2] * working_distance_mm))


@dataclass(frozen=True)
class LaserScene:
    """A simulated profile sensor and its calibration (:func:`laser_scene`).

    ``boards`` are the board corners of the calibration views (a :class:`Dataset`), ``laser_pixels``
    (M, 2) with ``laser_view`` (M,) the laser line seen on each board (noisy), ``profile_mm`` (K, 3)
    true points of a test object on the sheet (camera frame) and ``profile_pixels`` (K, 2) their
    noisy pixels; ``sheet`` the true sheet.
    """

    boards: Dataset
    sheet: object
    laser_pixels: np.ndarray
    laser_view: np.ndarray
    profile_mm: np.ndarray
    profile_pixels: np.ndarray


def board_line(intr: Intrinsics, pose: Pose, sheet, image_size, extent_mm, step_mm: float, z_mm: float = 0.0):
    """Points of the line where ``sheet`` meets the board plane ``Z = z_mm`` of ``pose``, on the board.

    ``extent_mm`` ``(x0, y0, x1, y1)`` bounds the board (world mm). Returns the world points (M, 3) and
    their pixels (M, 2), every ``step_mm`` along the line, inside the image.
    """
    s = pose.matrix
    n_w = s.T @ np.asarray(sheet.normal)  # the sheet in the board's frame: n_w . X_w = d_w
    d_w = sheet.distance_mm - np.asarray(sheet.normal) @ np.asarray(pose.tvec_mm)
    # on Z = z: n_x x + n_y y = d_w - n_z z, a line in the board plane
    nx, ny = n_w[0], n_w[1]
    c = d_w - n_w[2] * z_mm
    h = np.hypot(nx, ny)
    point = np.array([nx, ny]) * c / h**2
    direction = np.array([-ny, nx]) / h
    half = np.hypot(extent_mm[2] - extent_mm[0], extent_mm[3] - extent_mm[1])
    centre = 0.5 * np.array([extent_mm[0] + extent_mm[2], extent_mm[1] + extent_mm[3]])
    t0 = (centre - point) @ direction
    t = t0 + np.arange(-half, half, step_mm)
    xy = point + t[:, None] * direction
    lo, hi = np.asarray(extent_mm[:2]), np.asarray(extent_mm[2:])
    inside = np.all((xy >= lo) & (xy <= hi), axis=1)
    pw = np.column_stack([xy[inside], np.full(np.count_nonzero(inside), z_mm)])
    pix = project(intr, pose, pw)
    w, hgt = image_size
    seen = (pix[:, 0] >= 0) & (pix[:, 0] <= w - 1) & (pix[:, 1] >= 0) & (pix[:, 1] <= hgt - 1)
    return pw[seen], pix[seen]


def laser_scene(
    intr: Intrinsics | None = None,
    n_views: int = 10,
    noise_px: float = 0.1,
    seed: int = 0,
    corners: tuple[int, int] = (11, 8),
    square_mm: float = 7.0,
    image_size=(640, 480),
    working_distance_mm: float = 200.0,
    triangulation_deg: float = 30.0,
    max_board_tilt_deg: float = 35.0,
    laser_step_mm: float = 0.17,
) -> LaserScene:
    """A profile sensor (:func:`scheimpflug_camera`, :func:`profile_sheet`), its calibration and a test object.

    Each calibration view holds a board (``corners`` inner corners, ``square_mm``) whose centre lies near
    where the optic axis meets the sheet (within 8 mm along it, 3 mm across it), turned 10 to
    ``max_board_tilt_deg`` from facing the camera about a random axis, rolled within 15 deg. The laser
    line on each board is sampled every ``laser_step_mm`` (about a pixel) over the board (a square
    beyond its corners). The test object is a sphere of radius 20 mm, 8 mm behind the working point:
    the lit, visible arc of its circle on the sheet. Every pixel gets Gaussian noise of ``noise_px``
    per axis.
    """
    intr = scheimpflug_camera() if intr is None else intr
    rng = np.random.default_rng(seed)
    sheet = profile_sheet(triangulation_deg, working_distance_mm)
    nx, ny = corners
    gx, gy = np.meshgrid(np.arange(nx) * square_mm, np.arange(ny) * square_mm)
    board = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    centre_w = np.array([0.5 * (nx - 1) * square_mm, 0.5 * (ny - 1) * square_mm, 0.0])
    extent = (-square_mm, -square_mm, nx * square_mm, ny * square_mm)
    n = np.asarray(sheet.normal)
    along = np.cross(n, [1.0, 0.0, 0.0])
    working = np.array([0.0, 0.0, working_distance_mm])
    pts, pixs, views, poses, lpix, lview = [], [], [], [], [], []
    for v in range(n_views):
        tilt = np.radians(rng.uniform(10.0, max_board_tilt_deg))
        az = rng.uniform(0, 2 * np.pi)
        roll = np.radians(rng.uniform(-15.0, 15.0))
        axis = np.array([np.cos(az), np.sin(az), 0.0])
        turn = rodrigues(axis * tilt) @ rot_z(roll)  # the board's axes in the camera frame: facing, turned
        target = working + rng.uniform(-8, 8) * np.array([1.0, 0.0, 0.0]) + rng.uniform(-8, 8) * along
        target = target + rng.uniform(-3, 3) * n
        pose = Pose.from_arrays(matrix_to_rodrigues(turn), target - turn @ centre_w)
        pw, pix = simulate_view(intr, pose, board, image_size, noise_px, rng)
        _, line_pix = board_line(intr, pose, sheet, image_size, extent, laser_step_mm)
        pts.append(pw)
        pixs.append(pix)
        views.append(np.full(len(pw), v))
        poses.append(pose)
        lpix.append(line_pix + rng.normal(0.0, noise_px, line_pix.shape))
        lview.append(np.full(len(line_pix), v))
    boards = Dataset(np.vstack(pts), np.vstack(pixs), np.concatenate(views), intr, tuple(poses), tuple(image_size))
    profile = _sphere_profile(sheet, working + np.array([0.0, 0.0, 8.0]), 20.0, intr, image_size)
    profile_pix = project(intr, Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), profile)
    return LaserScene(
        boards,
        sheet,
        np.vstack(lpix),
        np.concatenate(lview),
        profile,
        profile_pix + rng.normal(0.0, noise_px, profile_pix.shape),
    )


def _sphere_profile(sheet, centre_mm: np.ndarray, radius_mm: float, intr: Intrinsics, image_size) -> np.ndarray:
    """Points of the circle where the sheet cuts a sphere that the camera sees and the laser lights, (K, 3) mm.

    The laser sits on the sheet at the height of the camera (``Y``-axis side, ``Z = 0``).
    """
    n = np.asarray(sheet.normal)
    h = n @ centre_mm - sheet.distance_mm
    c = centre_mm - h * n
    r = np.sqrt(radius_mm**2 - h**2)
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.cross(n, e1)
    t = np.linspace(0, 2 * np.pi, int(2 * np.pi * r / 0.1), endpoint=False)
    x = c + r * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
    laser = np.array([0.0, sheet.distance_mm / n[1], 0.0]) if abs(n[1]) > 1e-9 else c - 500 * e2
    outward = x - centre_mm
    seen = (np.sum(outward * -x, axis=1) > 0) & (np.sum(outward * (laser - x), axis=1) > 0)
    pix = project(intr, Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), x)
    w, hgt = image_size
    seen &= (pix[:, 0] >= 0) & (pix[:, 0] <= w - 1) & (pix[:, 1] >= 0) & (pix[:, 1] <= hgt - 1)
    return x[seen]


def laser_truth(scene: LaserScene, view_ids, **extra) -> dict:
    """``truth.json`` of a laser scene: the camera and poses (:func:`truth_dict`), the sheet, the test object's
    true points ``profile_mm`` (camera frame, in profile.csv's order) and ``extra``."""
    b = scene.boards
    return truth_dict(
        b.intrinsics,
        b.image_size,
        b.poses,
        view_ids,
        sheet={"normal": [float(x) for x in scene.sheet.normal], "distance_mm": float(scene.sheet.distance_mm)},
        profile_mm=scene.profile_mm.round(9).tolist(),
        **extra,
    )


def render_laser_scene(
    scene: LaserScene,
    noise_gray: float,
    seed: int,
    saturate: bool = False,
    square_mm: float = 7.0,
    progress: bool | None = None,
):
    """Images of each calibration view: ``(board image, LaserImage)`` pairs (:mod:`tiltcal.sim.render`).

    The board is :func:`laser_scene`'s (11 x 8 inner corners of ``square_mm``); the laser line is drawn
    with speckle, its peak 150 grey above the background, or 400 (clipped at 255) with ``saturate``.
    ``progress``: a bar on stderr (:class:`~tiltcal.base.progress.Progress`; None: on a terminal).
    """
    b = scene.boards
    target = Target("checkerboard", 11, 8, square_mm)
    rng = np.random.default_rng(seed)
    out = []
    bar = Progress(len(b.poses), "render", enabled=progress)
    try:
        for pose in b.poses:
            board = render_target(b.intrinsics, pose, target, b.image_size, noise_gray=noise_gray, rng=rng)
            line = render_laser_line(
                b.intrinsics, pose, scene.sheet.normal, scene.sheet.distance_mm, b.image_size,
                peak_grey=400.0 if saturate else 150.0, noise_gray=noise_gray, rng=rng,
                extent_mm=(-square_mm, -square_mm, 11 * square_mm, 8 * square_mm),
            )
            out.append((board, line))
            bar.advance()
    finally:
        bar.stop()
    return out
