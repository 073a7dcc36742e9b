"""The renderer's compiled checkerboard sampling (tiltcal.sim._render) against its NumPy path."""

import numpy as np
import pytest

from tiltcal.images.targets import Target
from tiltcal.model.camera import look_at_pose
from tiltcal.sim import render
from tiltcal.sim.simulate import paper_camera


class _Reference:
    """The same board through the NumPy path: another kind, the checkerboard's own reflectance."""

    kind = "reference"

    def __init__(self, target):
        self.target = target

    def reflectance(self, x, y):
        return self.target.reflectance(x, y)


@pytest.mark.parametrize("edge_supersample", [None, 8], ids=["regular", "jittered"])
def test_the_compiled_checkerboard_gives_the_numpy_paths_image_bit_for_bit(edge_supersample):
    board = Target("checkerboard", 9, 6, 10.0)
    centre = np.array([40.0, 25.0, 0.0])
    # the board seen obliquely and partly off the image: on, off and beyond the board, and its margin
    pose = look_at_pose(centre + 200.0 * np.array([0.45, 0.3, -0.84]), centre + [25.0, 0.0, 0.0], 0.3)
    kw = {"supersample": 2, "edge_supersample": edge_supersample, "noise_gray": 0.0}
    compiled = render.render_target(paper_camera(), pose, board, (640, 480), **kw)
    reference = render.render_target(paper_camera(), pose, _Reference(board), (640, 480), **kw)
    assert np.array_equal(compiled, reference)
    assert len(np.unique(compiled)) > 20  # edges, squares, the margin and the background all drawn


def test_the_compiled_sampling_refuses_a_pixel_outside_the_image():
    from tiltcal.sim import _render

    hom = np.zeros((3, 3, 3))
    out = np.empty((1, 4))
    with pytest.raises(ValueError, match="outside"):
        _render.checker_grey(hom, 2, 2, np.array([[2, 0]]), 2, np.empty(0), np.empty(0), 1.0,
                             (10.0, 0.0, 0.0, 1.0, 1.0, 9, 6), out)
    with pytest.raises(ValueError, match="jitter"):
        _render.checker_grey(hom, 2, 2, np.array([[1, 0]]), 2, np.zeros(3), np.zeros(3), 1.0,
                             (10.0, 0.0, 0.0, 1.0, 1.0, 9, 6), out)
