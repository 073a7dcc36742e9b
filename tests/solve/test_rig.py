"""The joint calibration of a rig (solve/rig.py): composition, normal equations, the fit, refusals, triangulation."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from tiltcal.base.errors import CalibrationError
from tiltcal.model.camera import Pose, project
from tiltcal.model.points import PointSet
from tiltcal.sim.rig import point_sets, stereo_piv_rig, volume_points
from tiltcal.solve.pipeline import CalibrationOptions
from tiltcal.solve.rig import (
    _camera_data,
    _evaluate,
    calibrate_rig,
    compose,
    invert,
    rig_layout,
    triangulate_rig,
)

PITCH = (0.0055, 0.0055)
NAMED = CalibrationOptions(model="k2+tilt")


@pytest.fixture(scope="module")
def scene():
    return stereo_piv_rig(seed=3)


@pytest.fixture(scope="module")
def rig(scene):
    return calibrate_rig(point_sets(scene), PITCH, [scene.image_size] * 2, scene.names, NAMED)


def test_compose_is_opencvs_compose_rt_with_its_derivatives():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(20, 6)), rng.normal(size=(20, 6))
    a[:, :3] *= 1.5
    pose, d_a, d_b = compose(a, b)
    for k in range(20):
        r3, t3, dr3dr1, _, dr3dr2, _, dt3dr1, dt3dt1, dt3dr2, dt3dt2 = cv2.composeRT(b[k, :3], b[k, 3:], a[k, :3],
                                                                                     a[k, 3:])
        np.testing.assert_allclose(pose[k], np.r_[r3.ravel(), t3.ravel()], atol=1e-12)
        np.testing.assert_allclose(d_a[k, :3, :3], dr3dr2, atol=1e-9)
        np.testing.assert_allclose(d_b[k, :3, :3], dr3dr1, atol=1e-9)
        np.testing.assert_allclose(d_a[k, 3:, :3], dt3dr2, atol=1e-9)
        np.testing.assert_allclose(d_a[k, 3:, 3:], dt3dt2, atol=1e-12)
        np.testing.assert_allclose(d_b[k, 3:, :3], dt3dr1, atol=1e-9)
        np.testing.assert_allclose(d_b[k, 3:, 3:], dt3dt1, atol=1e-12)


def test_invert_undoes_a_pose():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(10, 6))
    np.testing.assert_allclose(compose(invert(p), p)[0], 0.0, atol=1e-12)


def test_the_rigs_normal_equations_are_those_of_its_residuals(rig, scene):
    """The chain rule through the composition: J^T J and J^T r against a finite-difference Jacobian."""
    sets = point_sets(scene)
    data = [_camera_data(cal, pts, cv) for cal, pts, cv in zip(rig.calibrations, sets, rig.camera_views)]
    starts, at = rig_layout([cal.model.n_parameters for cal in rig.calibrations])
    n_rig = int(starts[-1]) + 6
    x = np.concatenate([i.vector(c.model.parameter_names) for i, c in zip(rig.intrinsics, rig.calibrations)]
                       + [rig.rig_poses[1].vector()] + [p.vector() for p in rig.target_poses])
    x[n_rig:] += 1e-3  # off the minimum: a gradient to compare
    r, eq = _evaluate(x, True, data, starts, at, n_rig, len(rig.view_ids))
    jac = np.empty((r.size, len(x)))
    for j in range(len(x)):
        h = 1e-6 * max(abs(x[j]), 1.0)
        e = np.zeros_like(x)
        e[j] = h
        jac[:, j] = -(_evaluate(x + e, False, data, starts, at, n_rig, len(rig.view_ids))[0]
                      - _evaluate(x - e, False, data, starts, at, n_rig, len(rig.view_ids))[0]).ravel() / (2 * h)
    a, g = eq.dense()
    scale = np.sqrt(np.outer(np.diag(a), np.diag(a)))
    np.testing.assert_allclose(a / scale, jac.T @ jac / scale, atol=2e-5)
    np.testing.assert_allclose(g, jac.T @ r.ravel(), rtol=1e-4, atol=1e-6 * np.abs(g).max())


def test_the_rig_finds_the_truth_within_its_sigmas(rig, scene):
    for c in range(2):
        names = rig.calibrations[c].model.parameter_names
        err = rig.intrinsics[c].vector(names) - scene.intrinsics[c].vector(names)
        sigma = np.sqrt(np.diag(rig.intrinsic_covariance(c)))
        assert np.all(np.abs(err) <= 4 * sigma + 1e-12), (c, err / sigma)
    err = rig.rig_poses[1].vector() - scene.rig_poses[1].vector()
    assert np.all(np.abs(err) <= 4 * rig.rig_pose_sigma(1)), err / rig.rig_pose_sigma(1)
    assert rig.rig_pose_sigma(0).tolist() == [0.0] * 6
    for v, label in enumerate(rig.view_ids):
        truth = scene.target_poses[scene.view_ids.index(label)].vector()
        sigma = np.sqrt(np.diag(rig.covariance.pose(v)))
        assert np.all(np.abs(rig.target_poses[v].vector() - truth) <= 5 * sigma), label
    assert 0.9 * 0.1 * np.sqrt(2) < rig.rms_px < 1.1 * 0.1 * np.sqrt(2)
    assert rig.converged and not rig.warnings


def test_the_joint_fit_knows_more_than_each_camera_alone(rig, scene):
    """At the rig's solution, each camera's least-squares sigmas alone are wider than the joint ones (the shared
    target poses add information); much wider for the focal length and the centre."""
    sets = point_sets(scene)
    for c in range(2):
        d = _camera_data(rig.calibrations[c], sets[c], rig.camera_views[c])
        x = d.problem.pack(rig.intrinsics[c], rig.camera_poses(c))
        alone = d.problem.evaluate(x)[1].free(np.ones(len(x), bool)).covariance(rig.covariance.noise_variance
                                                                                / d.weight).intrinsic
        joint = rig.covariance.intrinsic[rig.intrinsic_slice(c), rig.intrinsic_slice(c)]
        assert np.all(np.diag(joint) <= np.diag(alone) * (1 + 1e-9))
        assert np.all(np.diag(joint)[:3] < 0.8 * np.diag(alone)[:3])


def test_a_cameras_composed_poses_and_covariance(rig, scene):
    cov = rig.camera_covariance(1)
    poses = rig.camera_poses(1)
    assert cov.pose.shape == (len(poses), 6, 6)
    cal = rig.calibrations[1]
    sets = point_sets(scene)[1]
    used = rig.inliers[1]
    proj = np.vstack([project(rig.intrinsics[1], poses[v], sets.points_w[sets.view == v]) for v in range(len(poses))])
    order = np.argsort(sets.view, kind="stable")
    np.testing.assert_allclose(sets.pixels[order] - proj, rig.residuals_px[1][order], atol=1e-9)
    assert used.all() and cal.inliers is None or used.sum() == cal.inliers.sum()


def test_a_camera_sharing_no_view_is_refused(scene):
    sets = point_sets(scene)
    relabelled = replace(sets[1], view_ids=tuple(f"other-{v}" for v in sets[1].view_ids))
    with pytest.raises(CalibrationError, match="camera cam1 shares no view label with any other camera"):
        calibrate_rig([sets[0], relabelled], PITCH, [scene.image_size] * 2, scene.names, NAMED)


def test_a_view_label_given_to_two_poses_is_refused_by_name(scene):
    sets = point_sets(scene)
    ids = list(sets[1].view_ids)
    ids[2], ids[5] = ids[5], ids[2]  # camera 1's images of two poses swapped
    with pytest.raises(CalibrationError, match=rf"view '({ids[2]}|{ids[5]})': camera cam[01]'s points and camera"):
        calibrate_rig([sets[0], replace(sets[1], view_ids=tuple(ids))], PITCH, [scene.image_size] * 2,
                      scene.names, NAMED)


def test_a_rig_needs_two_named_cameras(scene):
    sets = point_sets(scene)
    with pytest.raises(CalibrationError, match="two cameras or more"):
        calibrate_rig(sets[:1], PITCH, [scene.image_size], scene.names[:1], NAMED)
    with pytest.raises(CalibrationError, match="one distinct name each"):
        calibrate_rig(sets, PITCH, [scene.image_size] * 2, ["a", "a"], NAMED)
    with pytest.raises(CalibrationError, match="a tilt prior is not taken by a rig"):
        calibrate_rig(sets, PITCH, [scene.image_size] * 2, scene.names, replace(NAMED, tilt_prior=(0.0, 5.0, 1.0)))


def test_a_camera_that_cannot_be_calibrated_is_named(scene):
    sets = point_sets(scene)
    one_view = sets[1].view == 0
    bad = PointSet(sets[1].view_ids[:1], sets[1].view[one_view], sets[1].points_w[one_view], sets[1].pixels[one_view])
    with pytest.raises(CalibrationError, match="^camera cam1: "):
        calibrate_rig([sets[0], bad], PITCH, [scene.image_size] * 2, scene.names, NAMED)


def test_triangulated_points_hold_their_sigmas(rig, scene):
    rng = np.random.default_rng(7)
    held, pix = volume_points(scene, 300, 0.1, rng)
    point = np.repeat(np.arange(len(held)), 2)
    camera = np.tile([0, 1], len(held))
    pixels = np.stack(pix, axis=1).reshape(-1, 2)
    keep = np.isfinite(pixels[:, 0])
    models = [c.model for c in rig.calibrations]
    true = np.empty_like(pixels)
    for c in range(2):
        true[camera == c] = project(scene.intrinsics[c], scene.rig_poses[c], held[point[camera == c]])
    n_rig = sum(m.n_parameters for m in models) + 6
    exact = triangulate_rig(scene.intrinsics, models, scene.rig_poses, [0.1, 0.1], np.zeros((n_rig, n_rig)),
                            point[keep], camera[keep], true[keep])
    np.testing.assert_allclose(exact.points_mm[exact.converged], held[exact.converged], atol=1e-7)
    tri = triangulate_rig(rig.intrinsics, models, rig.rig_poses, rig.noise_px, rig.fit_covariance,
                          point[keep], camera[keep], pixels[keep])
    ok = tri.converged
    assert ok.mean() > 0.9
    err = np.linalg.norm(tri.points_mm[ok] - held[ok], axis=1)
    # one rig's error is shared by every point: the sigma within a factor 3 of it, not 10 or 100 times off
    assert 1 / 3 < np.sqrt(np.mean(tri.sigma_mm[ok] ** 2)) / np.sqrt(np.mean(err**2)) < 3
    pixel_only = np.sqrt(np.trace(tri.covariance_mm2[ok], axis1=1, axis2=2))
    assert np.all(tri.sigma_mm[ok] >= pixel_only * 0.999)


def test_pose_class_roundtrip_of_the_composition(scene):
    """The rig's composition is the simulator's: the captures' poses are rig o target."""
    for c in range(2):
        for v, target in enumerate(scene.target_poses):
            p = compose(scene.rig_poses[c].vector(), target.vector())[0]
            np.testing.assert_allclose(p, scene.captures[c].poses[v].vector(), atol=1e-9)
    assert isinstance(scene.rig_poses[0], Pose)


def test_a_term_a_camera_dropped_on_ambiguous_evidence_is_judged_by_the_rig():
    """Seed 2: both cameras alone leave decentering "not ruled out" (p < 0.1), and their own sigmas carry the change
    it makes (the camera frame along the tilt-decentering valley); the rig rules it out (the other camera pins the
    target poses), so auto's rig sigmas are the named model's. Seed 7: the rig too leans to camera 1's decentering,
    and the change it makes to the rig block widens the sigmas (one direction: rank one)."""
    plain = stereo_piv_rig(seed=2)
    auto = calibrate_rig(point_sets(plain), PITCH, [plain.image_size] * 2, plain.names, CalibrationOptions())
    named = calibrate_rig(point_sets(plain), PITCH, [plain.image_size] * 2, plain.names, NAMED)
    assert [c.tilt_evidence.ambiguous() for c in auto.calibrations] == [("both",), ("both",)]
    assert all(c.bias is not None for c in auto.calibrations)
    assert auto.choice_bias is None
    np.testing.assert_allclose(auto.rig_pose_sigma(1), named.rig_pose_sigma(1), rtol=1e-6)

    leaning = stereo_piv_rig(seed=7)
    auto = calibrate_rig(point_sets(leaning), PITCH, [leaning.image_size] * 2, leaning.names, CalibrationOptions())
    named = calibrate_rig(point_sets(leaning), PITCH, [leaning.image_size] * 2, leaning.names, NAMED)
    assert auto.choice_bias is not None
    assert np.linalg.matrix_rank(auto.choice_bias, tol=1e-9 * np.abs(auto.choice_bias).max()) == 1
    assert np.all(auto.rig_pose_sigma(1) >= named.rig_pose_sigma(1)) and np.any(
        auto.rig_pose_sigma(1) > 1.5 * named.rig_pose_sigma(1))
    err = auto.rig_poses[1].vector() - leaning.rig_poses[1].vector()
    assert np.all(np.abs(err) <= 4 * auto.rig_pose_sigma(1))
