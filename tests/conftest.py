"""Shared fixtures: seeded random cameras and 2.5-D views; the comparison of two JSON documents."""

import math

import numpy as np
import pytest

from tiltcal.model.camera import look_at_pose
from tiltcal.sim.simulate import board_points, random_camera, simulate_view


def random_view(rng, intr=None, max_tilt_deg=15.0, noise_px=0.0, corners=15, image_size=(640, 480)):
    """A random tilted camera looking at a 2.5-D board from a random direction."""
    intr = intr or random_camera(rng, max_tilt_deg)
    pw = board_points(corners, 6.0, (0.0, 20.0, 40.0))
    half = 0.5 * (corners - 1) * 6.0
    target = np.array([half, half, 20.0])
    ang = np.radians(rng.uniform(10, 35))
    az = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), -np.cos(ang)])
    pose = look_at_pose(target + rng.uniform(140, 200) * direction, target, rng.uniform(-0.5, 0.5))
    pw, pix = simulate_view(intr, pose, pw, image_size, noise_px, rng)
    return intr, pose, pw, pix


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def same_document(a, b, nan_equal: bool = False) -> bool:
    """Documents equal up to the last bit of a float (degrees -> radians -> degrees); NaN equals NaN if asked."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same_document(a[k], b[k], nan_equal) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same_document(x, y, nan_equal) for x, y in zip(a, b))
    if isinstance(a, float):
        close = a == b or abs(a - b) <= 1e-14 * max(abs(a), abs(b))
        return isinstance(b, float) and (close or (nan_equal and math.isnan(a) and math.isnan(b)))
    return a == b and type(a) is type(b)
