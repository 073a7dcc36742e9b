"""A simulated stereo-PIV rig: Scheimpflug cameras viewing one light sheet, a checkerboard traversed through it.

The geometry, in a laboratory frame whose plane ``Z = 0`` is the light sheet (the cameras on its ``Z < 0`` side):

* Camera ``c`` of ``n`` looks at the origin from ``VIEW_ANGLE_DEG`` (35 deg) off the sheet normal, at the azimuth
  ``360 c / n`` deg on the cone about it: two cameras are at +-35 deg in the ``X-Z`` plane, 70 deg apart (angular
  stereo PIV), more are spread around the cone.
* Every camera: a ``LENS_FOCAL_MM`` (50 mm) lens, 1280 x 1024 pixels of 5.5 um (7.04 x 5.63 mm), its centre of
  distortion within 10 px of the image centre, a mild barrel ``k1 = -3e-4 mm^-2`` (+-20 %: 4-6 px at the corner).
* Scheimpflug: the sensor is tilted by ``tilt_deg`` so that the sheet is in focus, the sensor, lens and sheet
  planes meeting in one line: ``tan(tilt) = m tan(35 deg)`` fixes the magnification ``m`` (0.125 at 5 deg), and the
  thin lens the sheet's distance ``a = f (1 + 1/m)`` (450 mm) and the sensor's ``lambda = f (1 + m)`` (56.2 mm)
  along the optic axis. The sensor turns about its axis parallel to the line where the sheet meets the lens
  plane: for two cameras about its ``y`` axis, ``sigma = +tilt`` for camera 0 and ``-tilt`` for camera 1, ``rho =
  0``. Each camera sees about 56 x 45 mm of the sheet (68 mm along ``X``, keystoned).
* The board: a checkerboard of 19 x 14 inner corners (a dense PIV target: a narrow lens with little distortion
  needs many points to tell its tilt from decentering) whose pitch makes them span 55 % of the field's height
  (1.9 mm at 5 deg, rounded to 0.1 mm). In each pose its centre is within 25 % of the field's height of the
  origin along ``X`` and 8 % along ``Y``, within ``TRAVERSE_MM`` (3 mm) of the sheet along its normal (a traverse
  through the sheet), the board tilted 15 to 25 deg about a random in-plane axis and rolled within +-30 deg about
  its normal. Corners outside an image are not seen there (a few views of a camera miss some). The last
  ``single_camera_poses`` poses are seen by one camera each (camera ``k mod n`` for the ``k``-th of them).
* The reference frame is camera 0's lens frame; the sheet in it is :attr:`RigScene.sheet`.

Pixels are detected as :func:`tiltcal.sim.simulate.visible_pixels` detects them (Gaussian noise, a margin inside
the image).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from tiltcal.base.progress import Progress
from tiltcal.images.targets import Target
from tiltcal.laser.sheet import Sheet
from tiltcal.model.camera import Intrinsics, Pose, look_at_pose, pixels_to_normalized
from tiltcal.model.points import PointSet, label_indices
from tiltcal.model.rotations import matrix_to_rodrigues, rodrigues, rot_z
from tiltcal.sim.render import render_target
from tiltcal.sim.simulate import Dataset, truth_dict, visible_pixels
from tiltcal.solve.rig import compose_pose

__all__ = [
    "RIG_IMAGE_SIZE",
    "RIG_PIXEL_MM",
    "LENS_FOCAL_MM",
    "VIEW_ANGLE_DEG",
    "TRAVERSE_MM",
    "RigScene",
    "stereo_piv_rig",
    "point_sets",
    "volume_points",
    "rig_truth",
    "rig_images",
    "render_rig",
]

RIG_IMAGE_SIZE = (1280, 1024)
RIG_PIXEL_MM = 0.0055
LENS_FOCAL_MM = 50.0
VIEW_ANGLE_DEG = 35.0
TRAVERSE_MM = 3.0  # the board's and the volume's reach either side of the sheet
_BOARD_CORNERS = (19, 14)


@dataclass(frozen=True)
class RigScene:
    """A simulated rig and its capture (:func:`stereo_piv_rig`).

    Attributes
    ----------
    names : tuple of str
        Camera names, ``"cam0"``, ``"cam1"``...
    intrinsics : tuple of Intrinsics
        The true camera of each name.
    rig_poses : tuple of Pose
        Camera from reference, ``P_c = R_c P_ref + t_c`` (mm); ``rig_poses[0]`` is the identity.
    target_poses : tuple of Pose
        Reference camera from target, one per view label.
    view_ids : tuple of str
        The view labels ``"0" .. "V-1"``.
    image_size : (width, height)
        Pixels, every camera's.
    target_points : (M, 3) array
        The board's inner corners in its own frame, mm (``Z = 0``), in the order of ``board.points_mm()``.
    captures : tuple of Dataset
        Per camera: the board points (target frame), their noisy pixels and views (indices into ``view_ids``) it
        sees; ``poses`` its camera-from-target pose ``rig_c o target_v`` of every view (those it does not see too).
    board : Target
        The checkerboard of ``target_points`` (to render and detect it).
    sheet : Sheet
        The light sheet in the reference frame (``normal . X = distance_mm``, the normal away from the cameras).
    geometry : str
        The set-up in a sentence (``truth.json``'s ``geometry``).
    """

    names: tuple[str, ...]
    intrinsics: tuple[Intrinsics, ...]
    rig_poses: tuple[Pose, ...]
    target_poses: tuple[Pose, ...]
    view_ids: tuple[str, ...]
    image_size: tuple[int, int]
    target_points: np.ndarray
    captures: tuple[Dataset, ...]
    board: Target
    sheet: Sheet
    geometry: str


def point_sets(scene: RigScene) -> list[PointSet]:
    """Each camera's capture as the points CSV reads it (:class:`~tiltcal.model.points.PointSet`): its views by
    label, numbered in their order (what ``tiltcal rig calibrate`` and :func:`~tiltcal.solve.rig.calibrate_rig`
    take)."""
    out = []
    for d in scene.captures:
        view, ids = label_indices(np.asarray(scene.view_ids)[d.view])
        out.append(PointSet(ids, view, d.points_w, d.pixels))
    return out


def _scheimpflug_tilt(normal_lens: np.ndarray, magnification: float) -> tuple[float, float]:
    """``(rho, sigma)``, rad, of the sensor that focuses the plane of unit normal ``normal_lens`` (lens frame).

    The plane ``z = a - (n_x x + n_y y) / n_z`` through ``(0, 0, a)`` is imaged by the thin lens onto the
    (mirrored, ``z > 0``) sensor ``z = lambda + m (n_x x + n_y y) / n_z``: the three planes meet in one line
    (Scheimpflug). The sensor's normal is ``R``'s third row ``(-sin sigma, sin rho cos sigma, cos rho cos sigma)``.
    """
    n = np.asarray(normal_lens, float)
    s = np.array([-magnification * n[0] / n[2], -magnification * n[1] / n[2], 1.0])
    s /= np.linalg.norm(s)
    return float(np.arctan2(s[1], s[2])) + 0.0, float(np.arcsin(-s[0])) + 0.0  # + 0.0: no negative zero


def _cameras(n_cameras: int, magnification: float, rng: np.random.Generator) -> tuple[list[Pose], list[Intrinsics]]:
    """Each camera's lab-to-lens pose and its intrinsics (the module docstring)."""
    view = np.radians(VIEW_ANGLE_DEG)
    distance = LENS_FOCAL_MM * (1.0 + 1.0 / magnification)
    az = 2.0 * np.pi * np.arange(n_cameras) / n_cameras
    w, h = RIG_IMAGE_SIZE
    poses, intrinsics = [], []
    for a in az:
        centre = distance * np.array([np.sin(view) * np.cos(a), np.sin(view) * np.sin(a), -np.cos(view)])
        pose = look_at_pose(centre, np.zeros(3))
        rho, sigma = _scheimpflug_tilt(pose.matrix[:, 2], magnification)  # the sheet normal Z in the lens frame
        cod = (0.5 * (w - 1) + rng.uniform(-10, 10), 0.5 * (h - 1) + rng.uniform(-10, 10))
        k1 = -3e-4 * rng.uniform(0.8, 1.2)
        poses.append(pose)
        intrinsics.append(
            Intrinsics(float(LENS_FOCAL_MM * (1 + magnification)), cod, k1, 0.0, rho, sigma, (RIG_PIXEL_MM,) * 2)
        )
    return poses, intrinsics


def _board_pose(rng: np.random.Generator, middle: np.ndarray, field_mm: float) -> Pose:
    """A lab-from-board pose: the board ``middle`` (3,) near the origin, tilted and rolled (the module docstring)."""
    tilt = np.radians(rng.uniform(15.0, 25.0))
    axis = rng.uniform(0.0, 2.0 * np.pi)
    roll = np.radians(rng.uniform(-30.0, 30.0))
    turn = rodrigues(tilt * np.array([np.cos(axis), np.sin(axis), 0.0])) @ rot_z(roll)
    centre = np.append(rng.uniform(-1.0, 1.0, 2) * np.array([0.25, 0.08]) * field_mm, rng.uniform(-1, 1) * TRAVERSE_MM)
    return Pose.from_arrays(matrix_to_rodrigues(turn), centre - turn @ middle)


def stereo_piv_rig(
    n_cameras: int = 2,
    n_poses: int = 15,
    noise_px: float = 0.1,
    tilt_deg: float = 5.0,
    seed: int = 0,
    single_camera_poses: int = 2,
) -> RigScene:
    """A stereo-PIV rig of ``n_cameras`` Scheimpflug cameras and a checkerboard in ``n_poses`` poses (module docstring).

    Parameters
    ----------
    n_cameras : int
        At least 2.
    n_poses : int
        Board poses (views), more than ``single_camera_poses``.
    noise_px : float
        Gaussian pixel noise per coordinate, px.
    tilt_deg : float
        The sensors' Scheimpflug tilt, deg, in (0, 35): it fixes the magnification and the working distance.
    seed : int
        Of the cameras' centres of distortion and ``k1``, the board poses and the noise, drawn in that order.
    single_camera_poses : int
        The last poses, each seen by one camera only.

    Returns
    -------
    RigScene
    """
    if n_cameras < 2 or not 0 <= single_camera_poses < n_poses or not 0.0 < tilt_deg < VIEW_ANGLE_DEG:
        raise ValueError(
            f"a rig needs 2 or more cameras, fewer single-camera poses than poses and a tilt in (0, 35) deg: got "
            f"{n_cameras} cameras, {single_camera_poses} of {n_poses} poses, {tilt_deg!r} deg"
        )
    rng = np.random.default_rng(seed)
    m = np.tan(np.radians(tilt_deg)) / np.tan(np.radians(VIEW_ANGLE_DEG))
    lab, intrinsics = _cameras(n_cameras, m, rng)
    field_mm = RIG_IMAGE_SIZE[1] * RIG_PIXEL_MM / m  # the field's height on the sheet
    cols, rows = _BOARD_CORNERS
    board = Target("checkerboard", cols, rows, float(round(0.55 * field_mm / (rows - 1), 1)))
    xy = board.points_mm()
    points = np.column_stack([xy, np.zeros(len(xy))])
    middle = np.array([*(xy.min(axis=0) + xy.max(axis=0)) / 2, 0.0])
    ref_from_lab = lab[0]
    to_ref = ref_from_lab.matrix.T
    lab_from_ref = Pose.from_arrays(matrix_to_rodrigues(to_ref), -to_ref @ np.asarray(ref_from_lab.tvec_mm))
    rig_poses = (Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), *(compose_pose(p, lab_from_ref) for p in lab[1:]))
    target_poses = tuple(compose_pose(ref_from_lab, _board_pose(rng, middle, field_mm)) for _ in range(n_poses))

    shared = n_poses - single_camera_poses
    captures = []
    for c, (intr, rig) in enumerate(zip(intrinsics, rig_poses)):
        poses = tuple(compose_pose(rig, t) for t in target_poses)
        pts, pixs, views = [], [], []
        for v in (v for v in range(n_poses) if v < shared or (v - shared) % n_cameras == c):
            pix = visible_pixels(intr, poses[v], points, RIG_IMAGE_SIZE, noise_px, rng)
            seen = np.isfinite(pix[:, 0])
            pts.append(points[seen])
            pixs.append(pix[seen])
            views.append(np.full(int(seen.sum()), v))
        captures.append(Dataset(np.vstack(pts), np.vstack(pixs), np.concatenate(views), intr, poses, RIG_IMAGE_SIZE))

    normal = ref_from_lab.matrix[:, 2]  # the sheet normal Z, through the lab origin
    sheet = Sheet(tuple(float(x) for x in normal), float(normal @ np.asarray(ref_from_lab.tvec_mm)))
    geometry = (
        f"{n_cameras} cameras {VIEW_ANGLE_DEG:g} deg off the light sheet's normal at azimuths 360 c / {n_cameras} deg, "
        f"aimed at one point of it; {LENS_FOCAL_MM:g} mm lenses at magnification {m:.4f} (the sheet "
        f"{LENS_FOCAL_MM * (1 + 1 / m):.1f} mm, the sensor lambda = {LENS_FOCAL_MM * (1 + m):.2f} mm along the axis), "
        f"{RIG_IMAGE_SIZE[0]}x{RIG_IMAGE_SIZE[1]} px of {RIG_PIXEL_MM * 1e3:g} um, sensors tilted {tilt_deg:g} deg "
        f"(Scheimpflug: tan(tilt) = m tan({VIEW_ANGLE_DEG:g} deg)); a checkerboard of {cols}x{rows} inner corners of "
        f"{board.pitch_mm:g} mm within {TRAVERSE_MM:g} mm of the sheet, tilted 15-25 deg, rolled within 30 deg; the "
        f"last {single_camera_poses} poses seen by one camera each; reference frame: cam0's lens frame"
    )
    return RigScene(
        tuple(f"cam{c}" for c in range(n_cameras)),
        tuple(intrinsics),
        rig_poses,
        target_poses,
        tuple(str(v) for v in range(n_poses)),
        RIG_IMAGE_SIZE,
        points,
        tuple(captures),
        board,
        sheet,
        geometry,
    )


def volume_points(
    scene: RigScene, n_points: int, noise_px: float, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Held-out points of the measurement volume and their noisy pixels in every camera.

    The volume is the rectangle of the sheet that bounds what every camera sees of it (camera 0's pixels every
    32 px back-projected onto the sheet, kept where every other camera sees them), ``TRAVERSE_MM`` either side
    of the sheet. Points are drawn uniformly in it and kept when two cameras or more see them
    (:func:`~tiltcal.sim.simulate.visible_pixels`, Gaussian noise of ``noise_px`` per coordinate).

    Parameters
    ----------
    scene : RigScene
    n_points : int
    noise_px : float
        px.
    rng : numpy.random.Generator

    Returns
    -------
    points : (n_points, 3) array
        Reference frame, mm.
    pixels : tuple of (n_points, 2) arrays
        Per camera, px: NaN rows where the camera does not see the point.
    """
    n, d = np.asarray(scene.sheet.normal), scene.sheet.distance_mm
    e1 = np.cross([0.0, 1.0, 0.0], n)
    e1 /= np.linalg.norm(e1)
    axes = np.column_stack([e1, np.cross(n, e1)])  # (3, 2): in the sheet
    w, h = scene.image_size
    uv = np.stack(np.meshgrid(np.arange(0.0, w, 32.0), np.arange(0.0, h, 32.0)), -1).reshape(-1, 2)
    rays = np.column_stack([pixels_to_normalized(scene.intrinsics[0], uv), np.ones(len(uv))])
    on_sheet = rays * (d / (rays @ n))[:, None]  # camera 0's rays meet the sheet
    common = np.ones(len(uv), bool)
    for intr, rig in zip(scene.intrinsics[1:], scene.rig_poses[1:]):
        common &= np.isfinite(visible_pixels(intr, rig, on_sheet, scene.image_size, 0.0, rng)[:, 0])
    inplane = on_sheet[common] @ axes
    lo, hi = inplane.min(axis=0), inplane.max(axis=0)
    cameras = list(zip(scene.intrinsics, scene.rig_poses))
    points, pixels = [np.empty((0, 3))], [[np.empty((0, 2))] for _ in cameras]
    while sum(len(p) for p in points) < n_points:
        st = rng.uniform(lo, hi, size=(2 * n_points, 2))
        p = st @ axes.T + (d + rng.uniform(-TRAVERSE_MM, TRAVERSE_MM, 2 * n_points))[:, None] * n
        pix = [visible_pixels(intr, rig, p, scene.image_size, noise_px, rng) for intr, rig in cameras]
        keep = np.sum([np.isfinite(q[:, 0]) for q in pix], axis=0) >= 2
        points.append(p[keep])
        for acc, q in zip(pixels, pix):
            acc.append(q[keep])
    return np.vstack(points)[:n_points], tuple(np.vstack(acc)[:n_points] for acc in pixels)


def rig_truth(scene: RigScene, noise_px: float) -> dict:
    """``truth.json`` of a rig (schema ``tiltcal-rig-truth/1``).

    ``cameras``: per camera its ``name``, :func:`~tiltcal.sim.simulate.truth_dict`'s keys and ``rig_pose``
    (``rvec`` rad, ``tvec_mm``: camera from reference); ``target_poses``: per view label the reference-from-target
    pose; ``board`` (``cols``, ``rows`` inner corners, ``square_mm``, the ``target`` spec), ``sheet`` (``normal``,
    ``distance_mm``, reference frame), ``noise_px`` and ``geometry`` (:attr:`RigScene.geometry`).
    """
    pose = lambda p: {"rvec": [float(x) for x in p.rvec], "tvec_mm": [float(x) for x in p.tvec_mm]}  # noqa: E731
    b = scene.board
    return {
        "schema": "tiltcal-rig-truth/1",
        "cameras": [
            {"name": name, **truth_dict(intr, scene.image_size), "rig_pose": pose(rig)}
            for name, intr, rig in zip(scene.names, scene.intrinsics, scene.rig_poses)
        ],
        "target_poses": {v: pose(p) for v, p in zip(scene.view_ids, scene.target_poses)},
        "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.pitch_mm, "target": b.spec},
        "sheet": {"normal": list(scene.sheet.normal), "distance_mm": scene.sheet.distance_mm},
        "noise_px": float(noise_px),
        "geometry": scene.geometry,
    }


def rig_images(scene: RigScene) -> tuple[tuple[str, str], ...]:
    """``(camera name, view label)`` of the images :func:`render_rig` renders, in its order: each view a camera sees."""
    return tuple((name, scene.view_ids[v]) for name, d in zip(scene.names, scene.captures) for v in np.unique(d.view))


def render_rig(
    scene: RigScene, rng: np.random.Generator, noise_gray: float = 1.5, progress: bool | None = None
) -> Iterator[np.ndarray]:
    """The checkerboard images of :func:`rig_images`, one at a time: ``uint8`` (H, W) arrays.

    :func:`tiltcal.sim.render.render_target` of ``scene.board`` through each camera's pose of the view, with sensor
    noise of ``noise_gray`` grey levels drawn from ``rng``; about a second an image. ``progress``: a bar on stderr
    (:class:`~tiltcal.base.progress.Progress`; None: on a terminal).
    """
    jobs = rig_images(scene)
    bar = Progress(len(jobs), "render", enabled=progress)
    try:
        for name, label in jobs:
            d = scene.captures[scene.names.index(name)]
            pose = d.poses[scene.view_ids.index(label)]
            yield render_target(d.intrinsics, pose, scene.board, scene.image_size, noise_gray=noise_gray, rng=rng)
            bar.advance()
    finally:
        bar.stop()
