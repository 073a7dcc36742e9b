"""Shared fixtures: seeded random cameras and 2.5-D views."""

import numpy as np
import pytest

from tiltcal.simulate import board_points, look_at_pose, random_camera, simulate_view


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
