"""Every lens model of OpenCV's tilted family: projection against OpenCV, Jacobians, back-projection,
the OpenCV conversion, the LensModel layout, and the refinement (docs/model.md section 2)."""

import itertools

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltcal.model.camera import (
    Intrinsics,
    Pose,
    distort_frontal,
    from_opencv,
    pixels_to_normalized,
    pixels_to_sensor,
    project,
    project_lens,
    project_lens_jacobian,
    sensor_to_frontal,
    to_opencv,
    undistort_frontal,
)
from tiltcal.model.parameters import (
    DEFAULT_MODEL,
    INTRINSIC_NAMES,
    LENS_PARAMETER_NAMES,
    OPTIONAL_PARTS,
    PARAMETER_GROUPS,
    RADIAL_PARTS,
    LensModel,
    lens_model,
    parameter_names,
)
from tiltcal.model.rotations import tilt_matrix
from tiltcal.sim.simulate import multiview_dataset, planar_dataset
from tiltcal.solve.refine import cramer_rao_bound, refine, reprojection_residuals

# every model OpenCV has: each radial part times each subset of the optional parts (4 x 8 = 32)
MODELS = [
    lens_model("+".join([radial] + [p for p, on in zip(OPTIONAL_PARTS, bits) if on]))
    for radial in RADIAL_PARTS
    for bits in itertools.product((False, True), repeat=len(OPTIONAL_PARTS))
]
MODEL_IDS = [m.name for m in MODELS]
FULL = lens_model("rational+tangential+prism+tilt")

IMAGE_SIZE = (640, 480)
PIXEL_MM = (0.01, 0.01)
CORNERS_PX = np.array([[0.0, 0.0], [639.0, 0.0], [0.0, 479.0], [639.0, 479.0]])
# the power of the frontal radius each coefficient multiplies in its displacement (k1: r^3 = r * r^2, ...)
POWER = {"k1": 2, "k2": 4, "k3": 6, "k4": 2, "k5": 4, "k6": 6, "p1": 1, "p2": 1, "s1": 1, "s2": 3, "s3": 1, "s4": 3}
# largest displacement at the image corner over the corner radius, per group, shared by the group's
# coefficients (a tangential coefficient moves a point by up to 3 p r^2): at most ~5 % in all
BUDGET = {"radial": 0.03, "tangential": 0.01 / 3.0, "prism": 0.01}
COEFFICIENT_GROUPS = ("radial", "tangential", "prism")

HYPOTHESIS = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def _coefficients(model: LensModel) -> list[str]:
    """The model's distortion coefficients (k, p, s), in canonical order."""
    return [n for n in model.parameter_names if n in POWER]


def make_camera(model: LensModel, lam: float, cod, tilt_deg, units) -> Intrinsics:
    """A camera with exactly ``model``'s coefficients: each ``units`` value in [-1, 1] of its share of the budget.

    The coefficients scale with the frontal radius of the farthest image corner, so the distortion
    there stays below a few per cent whatever the focal length and the tilt (at most 10 deg).
    """
    tilt = np.radians(tilt_deg) if model.has("tilt") else np.zeros(2)
    sensor = pixels_to_sensor(CORNERS_PX, cod, PIXEL_MM)
    r_corner = np.hypot(*sensor_to_frontal(sensor, tilt_matrix(*tilt), lam).T).max()
    names = _coefficients(model)
    values = {}
    for group in COEFFICIENT_GROUPS:
        members = [n for n in names if n in PARAMETER_GROUPS[group]]
        for n in members:
            values[n] = units[names.index(n)] * BUDGET[group] / len(members) / r_corner ** POWER[n]
    k1, k2 = values.pop("k1", 0.0), values.pop("k2", 0.0)
    return Intrinsics(lam, (float(cod[0]), float(cod[1])), k1, k2, float(tilt[0]), float(tilt[1]), PIXEL_MM, **values)


def random_camera(model: LensModel, rng: np.random.Generator) -> Intrinsics:
    units = rng.uniform(-1, 1, len(_coefficients(model)))
    return make_camera(model, rng.uniform(4, 12), rng.uniform([300, 220], [340, 260]), rng.uniform(-10, 10, 2), units)


@st.composite
def cameras(draw):
    model = draw(st.sampled_from(MODELS))
    unit = st.floats(-1.0, 1.0)
    cod = (draw(st.floats(300.0, 340.0)), draw(st.floats(220.0, 260.0)))
    tilt = (draw(st.floats(-10.0, 10.0)), draw(st.floats(-10.0, 10.0)))
    units = [draw(unit) for _ in _coefficients(model)]
    return model, make_camera(model, draw(st.floats(4.0, 12.0)), cod, tilt, units)


def fov_points(intr: Intrinsics, rng: np.random.Generator, n: int = 300) -> np.ndarray:
    """Lens-frame points 100-1000 mm in front of the camera, over the field of view of the 640x480 sensor."""
    half = np.array([320.0, 240.0]) * np.array(PIXEL_MM) / intr.focal_length_mm
    z = rng.uniform(100.0, 1000.0, n)
    return np.column_stack([rng.uniform(-1, 1, (n, 2)) * half * z[:, None], z])


def opencv_pixels(intr: Intrinsics, points, rvec=(0.0, 0.0, 0.0), tvec=(0.0, 0.0, 0.0)) -> np.ndarray:
    k, d = to_opencv(intr)
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 3)
    pix, _ = cv2.projectPoints(pts, np.array(rvec, np.float64), np.array(tvec, np.float64), k, d)
    return pix[:, 0]


def image_grid(nu: int = 33, nv: int = 25) -> np.ndarray:
    """Pixels over the whole image, its border and corners included."""
    u, v = np.meshgrid(np.linspace(0.0, 639.0, nu), np.linspace(0.0, 479.0, nv))
    return np.column_stack([u.ravel(), v.ravel()])


def determinant(intr: Intrinsics, q: np.ndarray) -> np.ndarray:
    _, j = distort_frontal(intr, q, jacobian=True)
    return j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0]


def test_the_32_models():
    assert len(MODELS) == len(set(MODEL_IDS)) == 32
    assert FULL.parameter_names == LENS_PARAMETER_NAMES
    assert lens_model("k2+tilt") == DEFAULT_MODEL


def test_test_cameras_distort_a_few_percent_at_most():
    # the cameras of these tests are realistic: below ~5 % distortion over the image, never folding
    worst = 0.0
    for i, model in enumerate(MODELS):
        intr = random_camera(model, np.random.default_rng(i))
        pf = sensor_to_frontal(pixels_to_sensor(image_grid(), intr.cod_px, PIXEL_MM), intr.tilt, intr.focal_length_mm)
        q = undistort_frontal(intr, pf)
        assert np.all(determinant(intr, q) > 0)
        radius = np.hypot(*q.T)
        worst = max(worst, float(np.max(np.hypot(*(pf - q).T)[radius > 0] / radius[radius > 0])))
    assert 0.01 < worst < 0.05


# --- 1. projection: identical to OpenCV's tilted model ---------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_projection_matches_opencv(model):
    rng = np.random.default_rng(sum(map(ord, model.name)))
    for _ in range(4):
        intr = random_camera(model, rng)
        pl = fov_points(intr, rng)
        assert np.abs(project_lens(intr, pl) - opencv_pixels(intr, pl)).max() <= 1e-9
        # the same points through a non-trivial pose: P_l = S P_w + T
        pose = Pose.from_arrays(rng.normal(size=3) * 0.6, rng.normal(size=3) * [40.0, 40.0, 100.0])
        pw = (pl - np.array(pose.tvec_mm)) @ pose.matrix
        assert np.abs(pose.to_lens(pw) - pl).max() <= 1e-9
        ref = opencv_pixels(intr, pw, pose.rvec, pose.tvec_mm)
        assert np.abs(project(intr, pose, pw) - ref).max() <= 1e-9


@HYPOTHESIS
@given(case=cameras(), seed=st.integers(0, 2**32 - 1))
def test_projection_matches_opencv_property(case, seed):
    model, intr = case
    pl = fov_points(intr, np.random.default_rng(seed), 50)
    assert np.abs(project_lens(intr, pl) - opencv_pixels(intr, pl)).max() <= 1e-9


def test_projection_matches_opencv_with_every_coefficient_set():
    # coefficients a model does not estimate still act (held at their value): the full camera, any model
    rng = np.random.default_rng(5)
    intr = random_camera(FULL, rng)
    pl = fov_points(intr, rng)
    ref = opencv_pixels(intr, pl)
    assert np.abs(project_lens(intr, pl) - ref).max() <= 1e-9
    for model in (DEFAULT_MODEL, lens_model("k1"), lens_model("k3+prism")):
        pix, _, _ = project_lens_jacobian(intr, pl, names=model.parameter_names)
        assert np.abs(pix - ref).max() <= 1e-9


# --- 2. Jacobians ------------------------------------------------------------------------------------

# central-difference steps: a few 1e-4 px of pixel change for every parameter (R ~ 4 mm is the corner radius)
STEP = {"lambda": 1e-6, "u0": 1e-3, "v0": 1e-3, "rho": 1e-6, "sigma": 1e-6}
STEP.update({n: 1e-6 / 4.0**p for n, p in POWER.items()})


def _shifted(intr: Intrinsics, name: str, h: float) -> Intrinsics:
    v = intr.vector(LENS_PARAMETER_NAMES)
    v[LENS_PARAMETER_NAMES.index(name)] += h
    return Intrinsics.from_vector(v, intr.pixel_size_mm, LENS_PARAMETER_NAMES)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_parameter_jacobian_matches_central_differences(model):
    rng = np.random.default_rng(1000 + sum(map(ord, model.name)))
    for _ in range(2):
        intr = random_camera(model, rng)
        pl = fov_points(intr, rng, 200)
        pix, d_int, _ = project_lens_jacobian(intr, pl, names=LENS_PARAMETER_NAMES)
        assert d_int.shape == (len(pl), 2, len(LENS_PARAMETER_NAMES))
        np.testing.assert_array_equal(pix, project_lens(intr, pl))
        # every parameter, also those the model does not estimate (their derivative at their value, 0 here)
        for j, name in enumerate(LENS_PARAMETER_NAMES):
            h = STEP[name]
            fd = (project_lens(_shifted(intr, name, h), pl) - project_lens(_shifted(intr, name, -h), pl)) / (2 * h)
            column = d_int[..., j]
            scale = np.abs(column).max()
            assert scale > 0, name
            assert np.abs(fd - column).max() <= 1e-6 * scale, name


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_point_jacobian_matches_central_differences(model):
    rng = np.random.default_rng(2000 + sum(map(ord, model.name)))
    intr = random_camera(model, rng)
    pl = fov_points(intr, rng, 200)
    _, _, d_pts = project_lens_jacobian(intr, pl, names=model.parameter_names)
    assert d_pts.shape == (len(pl), 2, 3)
    h = 1e-6 * np.linalg.norm(pl, axis=1, keepdims=True)
    for a in range(3):
        e = np.zeros_like(pl)
        e[:, a:a + 1] = h
        fd = (project_lens(intr, pl + e) - project_lens(intr, pl - e)) / (2 * h)
        assert np.abs(fd - d_pts[..., a]).max() <= 1e-6 * np.abs(d_pts[..., a]).max()


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_model_jacobian_columns_equal_the_full_ones(model):
    rng = np.random.default_rng(3000 + sum(map(ord, model.name)))
    for intr in (random_camera(model, rng), random_camera(FULL, rng)):  # the model's coefficients, or all set
        pl = fov_points(intr, rng, 100)
        pix_all, d_all, p_all = project_lens_jacobian(intr, pl, names=LENS_PARAMETER_NAMES)
        pix, d_int, d_pts = project_lens_jacobian(intr, pl, names=model.parameter_names)
        columns = [LENS_PARAMETER_NAMES.index(n) for n in model.parameter_names]
        np.testing.assert_array_equal(pix, pix_all)
        np.testing.assert_array_equal(d_int, d_all[..., columns])
        np.testing.assert_array_equal(d_pts, p_all)
        # any order and subset of names
        names = tuple(reversed(model.parameter_names[::2]))
        np.testing.assert_array_equal(
            project_lens_jacobian(intr, pl, names=names)[1], d_all[..., [LENS_PARAMETER_NAMES.index(n) for n in names]]
        )


@pytest.mark.parametrize("model", MODELS[::3] + [FULL], ids=[m.name for m in MODELS[::3] + [FULL]])
@pytest.mark.parametrize("weighted", [False, True], ids=["unweighted", "weighted"])
def test_the_compiled_kernel_gives_the_numpy_references_blocks(model, weighted):
    # the refinement's kernel (_reprojection.c) against J from project_jacobian, view by view: J^T J, J^T r, r
    from tiltcal.model.camera import Pose, project_jacobian
    from tiltcal.solve.refine import ReprojectionProblem

    rng = np.random.default_rng(5000 + sum(map(ord, model.name)) + weighted)
    intr = random_camera(model, rng)
    counts = (1, 7, 40)  # unequal views, one of a single point
    # rotations small, none (the Taylor series of both rotations) and large; translations of a few mm
    poses = [Pose.from_arrays(rng.uniform(-0.4, 0.4, 3) * (v != 1), rng.uniform(-5, 5, 3)) for v in range(3)]
    lens = [fov_points(intr, rng, n) for n in counts]
    world = [(pl - np.asarray(p.tvec_mm)) @ p.matrix for p, pl in zip(poses, lens)]
    view = np.repeat(np.arange(3), counts)
    order = rng.permutation(len(view))  # the caller's order is not the view order
    pw = np.concatenate(world)[order]
    pix = np.concatenate([project_lens(intr, pl) for pl in lens])[order] + rng.normal(0, 0.3, (len(view), 2))
    weights = rng.uniform(0.2, 3.0, len(view)) if weighted else None
    problem = ReprojectionProblem.from_points(pw, pix, view[order], intr.pixel_size_mm, model, intr)
    x = problem.pack(intr, poses)
    w_sorted = None if weights is None else weights[problem.order]
    r, eq = problem.evaluate(x, True, w_sorted)
    r_only, none = problem.evaluate(x, False, w_sorted)
    assert none is None
    np.testing.assert_array_equal(r_only, r)
    sw = np.ones(len(view)) if weights is None else np.sqrt(weights)
    r_rows, point_rows = problem.jacobian_rows(x)  # every point's rows, unweighted
    for v in range(3):
        sorted_rows = np.flatnonzero(problem.view == v)
        rows = problem.order[sorted_rows]  # the same points in the caller's order
        assert np.all(view[order][rows] == v)
        p_hat, d_int, d_pose = project_jacobian(intr, poses[v], pw[rows], names=model.parameter_names)
        # project_jacobian's rotation columns are by the Rodrigues vector already (no left Jacobian needed)
        jac = np.concatenate([d_int, d_pose], axis=2) * sw[rows, None, None]
        res = (pix[rows] - p_hat) * sw[rows, None]
        np.testing.assert_allclose(r[sorted_rows], res, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(point_rows[sorted_rows], jac / sw[rows, None, None], rtol=1e-7,
                                   atol=1e-10 * np.abs(jac).max())
        np.testing.assert_allclose(r_rows[sorted_rows], res / sw[rows, None], rtol=1e-9, atol=1e-9)
        jtj = np.einsum("nai,naj->ij", jac, jac)
        jtr = np.einsum("nai,na->i", jac, res)
        n_c = model.n_parameters
        scale = np.abs(jtj).max()
        np.testing.assert_allclose(eq.v[v], jtj[n_c:, n_c:], rtol=1e-7, atol=1e-10 * scale)
        np.testing.assert_allclose(eq.w[v], jtj[:n_c, n_c:], rtol=1e-7, atol=1e-10 * scale)
        np.testing.assert_allclose(eq.u_views[v], jtj[:n_c, :n_c], rtol=1e-7, atol=1e-10 * scale)
        np.testing.assert_allclose(eq.g_p[v], jtr[n_c:], rtol=1e-7, atol=1e-10 * np.abs(jtr).max())
        np.testing.assert_allclose(eq.g_views[v], jtr[:n_c], rtol=1e-7, atol=1e-10 * np.abs(jtr).max())


def test_the_compiled_kernel_refuses_arrays_of_the_wrong_size():
    from tiltcal.solve import _reprojection

    pw, pix, starts, poses, lens = np.zeros((4, 3)), np.zeros((4, 2)), np.array([0, 4]), np.zeros(6), np.zeros(19)
    columns, r, empty = np.array([0, 1]), np.empty((4, 2)), np.empty(0)
    with pytest.raises(ValueError, match="points_w"):
        _reprojection.evaluate(np.zeros((3, 3)), pix, starts, poses, lens, columns, empty, r, empty, empty)
    with pytest.raises(ValueError, match="column"):
        _reprojection.evaluate(pw, pix, starts, poses, lens, np.array([17]), empty, r, empty, empty)
    with pytest.raises(ValueError, match="starts"):
        _reprojection.evaluate(pw, pix, np.array([1, 4]), poses, lens, columns, empty, r, empty, empty)
    with pytest.raises(ValueError, match="blocks"):
        _reprojection.evaluate(pw, pix, starts, poses, lens, columns, empty, r, np.empty(3), empty)
    with pytest.raises(TypeError, match="points_w: expected float64"):
        _reprojection.evaluate(pw.astype(np.float32), pix, starts, poses, lens, columns, empty, r, empty, empty)
    with pytest.raises(TypeError, match="starts: expected int64"):
        _reprojection.evaluate(pw, pix, starts.astype(float), poses, lens, columns, empty, r, empty, empty)
    with pytest.raises(ValueError, match="contiguous"):  # two columns of a matrix are not one buffer
        _reprojection.evaluate(pw, np.zeros((4, 4))[:, :2], starts, poses, lens, columns, empty, r, empty, empty)


def test_jacobian_names_default_and_unknown():
    rng = np.random.default_rng(6)
    intr = random_camera(FULL, rng)
    pl = fov_points(intr, rng, 20)
    _, d_default, _ = project_lens_jacobian(intr, pl)
    _, d_all, _ = project_lens_jacobian(intr, pl, names=LENS_PARAMETER_NAMES)
    np.testing.assert_array_equal(d_default, d_all[..., [LENS_PARAMETER_NAMES.index(n) for n in INTRINSIC_NAMES]])
    with pytest.raises(ValueError, match="unknown intrinsic 'k7'"):
        project_lens_jacobian(intr, pl, names=("lambda", "k7"))


# --- 3. back-projection ------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_pixel_ray_pixel_round_trip_over_the_image(model):
    rng = np.random.default_rng(5000 + sum(map(ord, model.name)))
    grid = image_grid()
    for _ in range(3):
        intr = random_camera(model, rng)
        n = pixels_to_normalized(intr, grid)
        assert np.isfinite(n).all()
        depth = rng.uniform(50.0, 2000.0, (len(n), 1))
        back = project_lens(intr, np.column_stack([n, np.ones(len(n))]) * depth)
        assert np.abs(back - grid).max() <= 1e-9
        # and OpenCV's projection of the same rays
        assert np.abs(opencv_pixels(intr, np.column_stack([n, np.ones(len(n))])) - grid).max() <= 1e-9


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_undistort_frontal_inverts_distort_frontal(model):
    rng = np.random.default_rng(6000 + sum(map(ord, model.name)))
    intr = random_camera(model, rng)
    lam = intr.focal_length_mm
    # ideal frontal points over (and a bit beyond) the image's frontal disc, the centre included
    pf_image = sensor_to_frontal(pixels_to_sensor(image_grid(), intr.cod_px, PIXEL_MM), intr.tilt, lam)
    r_max = 1.1 * np.hypot(*pf_image.T).max()
    angle, radius = rng.uniform(0, 2 * np.pi, 400), r_max * np.sqrt(rng.uniform(0, 1, 400))
    q = np.vstack([[0.0, 0.0], np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])])
    pf = distort_frontal(intr, q)
    assert np.abs(undistort_frontal(intr, pf) - q).max() <= 1e-12 * lam
    # and the other way round, from the distorted points of the image
    q_image = undistort_frontal(intr, pf_image)
    assert np.abs(distort_frontal(intr, q_image) - pf_image).max() <= 1e-12 * lam
    # the Jacobian distort_frontal returns is that of its values
    _, j = distort_frontal(intr, q, jacobian=True)
    h = 1e-7 * lam
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        fd = (distort_frontal(intr, q + e) - distort_frontal(intr, q - e)) / (2 * h)
        assert np.abs(fd - j[:, :, a]).max() <= 1e-7


# A camera whose radial part folds inside the image: r (1 - 0.1 r^2 + 0.003 r^4) (mm) rises to 1.30 mm
# at r = 2.06 mm, falls to 0.67 mm at r = 3.97 mm and rises again. A distorted radius above 1.30 mm has
# no preimage on the branch through the centre, only on the outer one, where the lens never images.
FOLDING = dict(
    focal_length_mm=4.0, cod_px=(320.0, 240.0), k1=-0.1, k2=0.003, rho=0.0, sigma=0.0, pixel_size_mm=PIXEL_MM
)


@pytest.mark.parametrize(
    "extra", [{}, {"k3": 1e-12}, {"k4": 1e-12}, {"p1": 1e-9}, {"s2": 1e-9}, {"p1": 2e-4, "s1": -3e-4, "k3": 2e-6}],
    ids=["k2", "k3", "rational", "tangential", "prism", "several"],
)
def test_a_folded_point_is_nan_in_every_model(extra):
    intr = Intrinsics(**FOLDING, **extra)
    rd = np.array([0.0, 0.5, 1.0, 1.2, 1.45, 2.0, 5.0, 20.0])
    pf = np.column_stack([rd * 0.8, rd * 0.6])
    q = undistort_frontal(intr, pf)
    inside = rd < 1.25
    assert np.isfinite(q[inside]).all()
    assert np.abs(distort_frontal(intr, q[inside]) - pf[inside]).max() <= 1e-12
    assert np.hypot(*q[inside].T).max() < 2.06  # the branch through the centre
    assert np.isnan(q[~inside]).all()  # beyond the fold: NaN, not the outer branch's preimage
    # the same through pixels: the centre of the image back-projects, its corners (4 mm) do not
    n = pixels_to_normalized(intr, np.vstack([[320.0, 240.0], [330.0, 245.0], CORNERS_PX]))
    assert np.isfinite(n[:2]).all() and np.isnan(n[2:]).all()


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    k1=st.floats(-0.1, 0.0),
    k2=st.floats(-3e-3, 3e-3),
    k3=st.floats(-2e-5, 2e-5),
    k4=st.floats(-0.02, 0.02),
    k5=st.floats(-1e-3, 1e-3),
    p=st.tuples(st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3)),
    s=st.tuples(st.floats(-1e-3, 1e-3), st.floats(-1e-5, 1e-5)),
    seed=st.integers(0, 2**32 - 1),
)
def test_undistort_frontal_is_nan_or_the_preimage_on_the_branch_of_the_centre(k1, k2, k3, k4, k5, p, s, seed):
    # strong barrel distortion that folds inside the frontal disc of radius 8 mm, any extra terms
    intr = Intrinsics(4.0, (320.0, 240.0), k1, k2, 0.0, 0.0, PIXEL_MM, k3=k3, k4=k4, k5=k5, p1=p[0], p2=p[1],
                      s1=s[0], s4=s[1])
    pf = np.random.default_rng(seed).uniform(-8.0, 8.0, (60, 2))
    q = undistort_frontal(intr, pf)
    ok = np.isfinite(q).all(axis=1)
    assert np.array_equal(ok, np.isfinite(q).any(axis=1))
    q, pf = q[ok], pf[ok]
    assert np.abs(distort_frontal(intr, q) - pf).max(initial=0.0) <= 1e-12
    # not folded on the way from the centre: the determinant stays positive along the segment to q
    t = np.linspace(0.0, 1.0, 400)[:, None, None]
    assert np.all(determinant(intr, t * q[None]) > 0)


# --- 4. OpenCV conversion ------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_opencv_round_trip(model):
    rng = np.random.default_rng(7000 + sum(map(ord, model.name)))
    for pixel_mm in ((0.01, 0.01), (0.0048, 0.0052)):
        intr = Intrinsics.from_vector(random_camera(model, rng).vector(LENS_PARAMETER_NAMES), pixel_mm,
                                      LENS_PARAMETER_NAMES)
        k, d = to_opencv(intr)
        assert k.shape == (3, 3) and d.shape == (14,)
        back = from_opencv(k, d, pixel_mm)
        a, b = back.vector(LENS_PARAMETER_NAMES), intr.vector(LENS_PARAMETER_NAMES)
        assert np.all(np.abs(a - b) <= 1e-12 * np.abs(b)), dict(zip(LENS_PARAMETER_NAMES, a - b))
        assert np.allclose(back.pixel_size_mm, pixel_mm, rtol=1e-12, atol=0)
        # the coefficients outside the model stay exactly 0
        outside = [n for n in LENS_PARAMETER_NAMES if n not in model.parameter_names]
        assert not np.any(back.vector(tuple(outside)))


OPENCV_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "rho", "sigma")


@pytest.mark.parametrize(
    "n, model",
    [(0, None), (4, "k2+tangential"), (5, "k3+tangential"), (8, "rational+tangential"),
     (12, "rational+tangential+prism"), (14, "rational+tangential+prism+tilt")],
)
def test_from_opencv_of_every_coefficient_count(n, model):
    rng = np.random.default_rng(8000 + n)
    full = random_camera(FULL, rng)
    k, d = to_opencv(full)
    intr = from_opencv(k, d[:n], PIXEL_MM)
    expected = np.zeros(14)
    expected[:n] = d[:n]
    np.testing.assert_allclose(to_opencv(intr)[1], expected, rtol=1e-12, atol=0)
    np.testing.assert_allclose(to_opencv(intr)[0], k, rtol=1e-14)
    # the coefficients of the vector are those of its model, exactly 0 elsewhere
    nonzero = {name for name in OPENCV_NAMES if intr.value(name) != 0.0}
    assert nonzero == set(OPENCV_NAMES[:n])
    if model is not None:
        assert nonzero == set(lens_model(model).parameter_names) - {"lambda", "u0", "v0"}
    pl = fov_points(full, rng, 100)
    ref, _ = cv2.projectPoints(pl.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d[:n] if n else None)
    assert np.abs(project_lens(intr, pl) - ref[:, 0]).max() <= 1e-9


def test_from_opencv_different_focal_lengths_and_bad_input():
    rng = np.random.default_rng(9)
    intr = random_camera(FULL, rng)
    k, d = to_opencv(intr)
    k[0, 0] *= 1.01  # fx and fy not tied by the pitch: read as the pitch ratio the fit implies
    cam = from_opencv(k, d, PIXEL_MM)
    assert cam.pixel_size_mm[1] == PIXEL_MM[1] and cam.pixel_size_mm[0] == pytest.approx(PIXEL_MM[0] / 1.01, rel=1e-12)
    pl = fov_points(intr, rng, 100)
    ref, _ = cv2.projectPoints(pl.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d)
    assert np.abs(project_lens(cam, pl) - ref[:, 0]).max() <= 1e-9
    with pytest.raises(ValueError, match="6 distortion coefficients; OpenCV has 4, 5, 8, 12 or 14"):
        from_opencv(k, d[:6], PIXEL_MM)
    k[0, 1] = 1.0
    with pytest.raises(ValueError, match="skew"):
        from_opencv(k, d, PIXEL_MM)


# --- 5. LensModel --------------------------------------------------------------------------------------


def test_lens_model_names_normalise():
    assert lens_model("tilt+K3").name == "k3+tilt"
    assert lens_model(" Tilt + prism+RATIONAL ").name == "rational+prism+tilt"
    assert lens_model("tangential+k1+tilt").name == "k1+tangential+tilt"
    assert lens_model("k2").parameter_names == ("lambda", "u0", "v0", "k1", "k2")
    model = lens_model("k2+tilt")
    assert lens_model(model) is model
    assert model.parameter_names == INTRINSIC_NAMES


@HYPOTHESIS
@given(
    radial=st.sampled_from(sorted(RADIAL_PARTS)),
    optional=st.sets(st.sampled_from(OPTIONAL_PARTS)),
    data=st.data(),
)
def test_lens_model_parses_its_parts_in_any_order(radial, optional, data):
    parts = data.draw(st.permutations([radial, *optional]))
    cased = [data.draw(st.sampled_from([p, p.upper(), p.title(), f" {p} "])) for p in parts]
    model = lens_model("+".join(cased))
    assert model.name == "+".join([radial] + [p for p in OPTIONAL_PARTS if p in optional])
    assert model.radial == radial
    assert all(model.has(p) == (p in optional) for p in OPTIONAL_PARTS)
    expected = set(PARAMETER_GROUPS["focal_length"] + PARAMETER_GROUPS["cod"] + RADIAL_PARTS[radial])
    for p in optional:
        expected |= set(PARAMETER_GROUPS[p])
    assert model.parameter_names == tuple(n for n in LENS_PARAMETER_NAMES if n in expected)
    assert lens_model(model.name) == model


@pytest.mark.parametrize(
    "name",
    ["k2+tilt+tilt", "rational+prism+Prism", "k2+k3", "k1+rational", "tilt", "tangential+prism", "", "k2+",
     "+k2", "k2+fisheye", "k4", "k2 tilt", "k2,tilt"],
)
def test_lens_model_refuses_bad_names(name):
    with pytest.raises(ValueError, match="unknown lens model") as error:
        lens_model(name)
    message = str(error.value)
    assert repr(name) in message  # the name as given
    assert "k1, k2, k3, rational" in message and "+tangential, +prism, +tilt" in message  # what is allowed
    assert "e.g. k2+tilt" in message


def test_lens_model_refuses_a_long_name_without_flooding_the_message():
    with pytest.raises(ValueError, match="unknown lens model") as error:
        lens_model("k2+" + "x" * 1000)
    assert len(str(error.value)) < 300


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_index_groups_point_at_their_names(model):
    names = model.parameter_names
    for group, members in PARAMETER_GROUPS.items():
        idxs = getattr(model, f"{group}_idxs")
        assert isinstance(idxs, tuple)
        assert [names[i] for i in idxs] == [n for n in members if n in names]
    # the groups partition the model's parameters
    every = sorted(i for g in PARAMETER_GROUPS for i in getattr(model, f"{g}_idxs"))
    assert every == list(range(model.n_parameters))
    assert [names[i] for i in model.radial_idxs] == list(RADIAL_PARTS[model.radial])
    assert bool(model.tilt_idxs) == model.has("tilt")
    assert bool(model.tangential_idxs) == model.has("tangential")
    assert bool(model.prism_idxs) == model.has("prism")
    np.testing.assert_array_equal(model.index(*names), np.arange(model.n_parameters))
    assert model.mask(*names).all() and not model.mask().any()


def test_index_groups_of_named_models():
    k2_tilt = lens_model("k2+tilt")
    assert (k2_tilt.focal_length_idxs, k2_tilt.cod_idxs, k2_tilt.radial_idxs, k2_tilt.tilt_idxs) == (
        (0,), (1, 2), (3, 4), (5, 6))
    assert k2_tilt.tangential_idxs == k2_tilt.prism_idxs == ()
    k3_tan_tilt = lens_model("k3+tangential+tilt")
    assert k3_tan_tilt.parameter_names == ("lambda", "u0", "v0", "k1", "k2", "k3", "p1", "p2", "rho", "sigma")
    assert k3_tan_tilt.radial_idxs == (3, 4, 5) and k3_tan_tilt.tangential_idxs == (6, 7)
    assert k3_tan_tilt.tilt_idxs == (8, 9)
    k1_prism = lens_model("prism+k1")
    assert k1_prism.parameter_names == ("lambda", "u0", "v0", "k1", "s1", "s2", "s3", "s4")
    assert k1_prism.prism_idxs == (4, 5, 6, 7) and k1_prism.tilt_idxs == ()
    assert FULL.radial_idxs == tuple(range(3, 9)) and FULL.tangential_idxs == (9, 10)
    assert FULL.prism_idxs == (11, 12, 13, 14) and FULL.tilt_idxs == (15, 16)
    np.testing.assert_array_equal(k3_tan_tilt.index("sigma", "k1"), [9, 3])
    np.testing.assert_array_equal(k3_tan_tilt.mask("p2", "lambda"), [1, 0, 0, 0, 0, 0, 0, 1, 0, 0])
    with pytest.raises(ValueError, match="model k3\\+tangential\\+tilt has no parameter 's1'; it has lambda, u0"):
        k3_tan_tilt.index("k1", "s1")


@HYPOTHESIS
@given(model=st.sampled_from(MODELS), batch=st.sampled_from([(), (3,), (2, 4)]), seed=st.integers(0, 2**32 - 1),
       fill=st.sampled_from([0.0, -1.5, np.nan]))
def test_expand_select_round_trip(model, batch, seed, fill):
    rng = np.random.default_rng(seed)
    values = rng.normal(size=batch + (model.n_parameters,))
    full = model.expand(values, fill)
    assert full.shape == batch + (len(LENS_PARAMETER_NAMES),)
    np.testing.assert_array_equal(model.select(full), values)
    for i, name in enumerate(LENS_PARAMETER_NAMES):
        if name in model.parameter_names:
            np.testing.assert_array_equal(full[..., i], values[..., model.parameter_names.index(name)])
        else:
            np.testing.assert_array_equal(full[..., i], np.full(batch, fill))
    # select of any full vector, then expand, keeps the model's entries and fills the others
    other = rng.normal(size=len(LENS_PARAMETER_NAMES))
    np.testing.assert_array_equal(model.select(model.expand(model.select(other))), model.select(other))
    # a covariance: its (C, C) block in the canonical places, 0 elsewhere
    a = rng.normal(size=(model.n_parameters, model.n_parameters))
    cov = a @ a.T
    big = model.expand_covariance(cov)
    assert big.shape == (17, 17)
    idx = [LENS_PARAMETER_NAMES.index(n) for n in model.parameter_names]
    np.testing.assert_array_equal(big[np.ix_(idx, idx)], cov)
    rest = np.ones((17, 17), bool)
    rest[np.ix_(idx, idx)] = False
    assert not big[rest].any()
    np.testing.assert_array_equal(model.select(model.select(big).T).T, cov)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_expand_agrees_with_intrinsics_vector(model):
    intr = random_camera(model, np.random.default_rng(10))
    np.testing.assert_array_equal(model.expand(intr.vector(model.parameter_names)), intr.vector(LENS_PARAMETER_NAMES))
    back = Intrinsics.from_vector(intr.vector(model.parameter_names), PIXEL_MM, model.parameter_names)
    assert back == intr


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_with_parts(model):
    for part in OPTIONAL_PARTS:
        on, off = model.with_parts(**{part: True}), model.with_parts(**{part: False})
        assert on.has(part) and not off.has(part)
        assert on.radial == off.radial == model.radial
        for other in OPTIONAL_PARTS:
            if other != part:
                assert on.has(other) == off.has(other) == model.has(other)
        assert (on if model.has(part) else off) == model
    assert model.with_parts() == model
    everything = model.with_parts(**dict.fromkeys(OPTIONAL_PARTS, True))
    assert everything.name == "+".join([model.radial, *OPTIONAL_PARTS])
    assert model.with_parts(**dict.fromkeys(OPTIONAL_PARTS, False)) == lens_model(model.radial)
    with pytest.raises(ValueError, match="no optional part 'tilts'; they are tangential, prism, tilt"):
        model.with_parts(tilts=False)  # a misspelt part is refused, not ignored


def test_parameter_names_of_a_model():
    model = lens_model("k1+prism")
    names = parameter_names(["a", "b"], model)
    assert names[: model.n_parameters] == list(model.parameter_names)
    assert names[model.n_parameters:] == [f"{p}[{v}]" for v in "ab" for p in ("rx", "ry", "rz", "tx", "ty", "tz")]


# --- 6. refinement: the model's Jacobian columns drive Levenberg-Marquardt -------------------------------


@pytest.mark.parametrize(
    "name, dataset",
    [("k3+tangential", "planar"), ("k1+prism+tilt", "planar"), ("k2+tangential+prism+tilt", "multiview"),
     ("rational+tilt", "multiview"), ("rational+tangential+prism+tilt", "planar")],
)
def test_refine_recovers_the_truth(name, dataset):
    model = lens_model(name)
    rng = np.random.default_rng(11)
    truth = random_camera(model, rng)
    if dataset == "planar":
        data = planar_dataset(truth, n_views=12, noise_px=0.0, seed=3)
    else:
        data = multiview_dataset(truth, n_views=6, noise_px=0.0, seed=3, corners=11, pitch_mm=10.0)
    # start at the truth but for the coefficients beyond the paper's model, each 30-60 % off
    extra = [n for n in _coefficients(model) if n not in INTRINSIC_NAMES]
    assert extra
    start = truth.vector(LENS_PARAMETER_NAMES)
    for n in extra:
        start[LENS_PARAMETER_NAMES.index(n)] *= 1.0 + rng.uniform(0.3, 0.6) * rng.choice([-1.0, 1.0])
    start = Intrinsics.from_vector(start, PIXEL_MM, LENS_PARAMETER_NAMES)
    assert np.abs(reprojection_residuals(data.points_w, data.pixels, data.view, start, data.poses)).max() > 0.01
    result = refine(data.points_w, data.pixels, data.view, start, data.poses, model=model, ftol=1e-12)
    assert result.converged and result.model == model
    assert result.rms_px < 1e-9
    est, true = result.intrinsics.vector(model.parameter_names), truth.vector(model.parameter_names)
    # to 1e-8 of every parameter's Cramer-Rao sigma at 1 px of noise: the rational model's numerator and
    # denominator nearly trade off (sigma ~1e6 times the value), so only there is 1e-6 relative out of reach
    sigma = np.sqrt(np.diag(cramer_rao_bound(data.points_w, data.view, truth, data.poses, 1.0, model=model).intrinsic))
    assert np.all(np.abs(est - true) <= 1e-8 * sigma), dict(zip(model.parameter_names, (est - true) / sigma))
    relative = np.abs(est - true) / np.abs(true)
    determined = [i for i, n in enumerate(model.parameter_names) if not (model.radial == "rational" and n in POWER
                                                                        and n[0] == "k")]
    assert np.all(relative[determined] <= 1e-6), dict(zip(model.parameter_names, relative))
    # the coefficients outside the model are held at their value (0)
    outside = tuple(n for n in LENS_PARAMETER_NAMES if n not in model.parameter_names)
    assert not np.any(result.intrinsics.vector(outside))


def test_a_kernel_that_is_not_built_says_how_to_build_it():
    from tiltcal.base.compiled import kernel
    from tiltcal.solve import _reprojection

    assert kernel("tiltcal.solve._reprojection") is _reprojection
    with pytest.raises(ImportError, match=r"tiltcal.solve._missing is not built: .*pip install \."):
        kernel("tiltcal.solve._missing")
