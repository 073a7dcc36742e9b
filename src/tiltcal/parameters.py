"""The parameter layout: the order of the estimated parameters and its named groups.

The refinement's parameter vector is ``[intrinsics | pose of view 0 | pose of view 1 | ...]``
(docs/model.md section 5). The intrinsics, in ``INTRINSIC_NAMES`` order (units in brackets)::

    lambda [mm], u0 [px], v0 [px], k1 [mm^-2], k2 [mm^-4], rho [rad], sigma [rad]

and each pose ``rx, ry, rz`` (Rodrigues vector, rad), ``tx, ty, tz`` (mm). Code names groups, never
positions: ``FOCAL_LENGTH``, ``COD``, ``RADIAL``, ``TILT`` index the intrinsics as COLMAP's camera
models name ``focal_length_idxs``; :func:`intrinsic_mask` builds the free-parameter masks.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "INTRINSIC_NAMES",
    "N_INTRINSICS",
    "FOCAL_LENGTH",
    "COD",
    "RADIAL",
    "TILT",
    "POSE_NAMES",
    "POSE_SIZE",
    "ROTATION",
    "TRANSLATION",
    "TZ",
    "MIN_VIEW_POINTS",
    "intrinsic_mask",
    "intrinsic_index",
    "parameter_names",
]

INTRINSIC_NAMES = ("lambda", "u0", "v0", "k1", "k2", "rho", "sigma")
N_INTRINSICS = len(INTRINSIC_NAMES)

FOCAL_LENGTH = (0,)  # lambda
COD = (1, 2)  # u0, v0: the centre of distortion
RADIAL = (3, 4)  # k1, k2
TILT = (5, 6)  # rho, sigma

POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
POSE_SIZE = len(POSE_NAMES)
ROTATION = (0, 1, 2)  # within a pose block
TRANSLATION = (3, 4, 5)
TZ = 5

# the (g)RAC closed form has 7 unknowns up to scale (docs/model.md section 3): 8 points at least
MIN_VIEW_POINTS = 8


def intrinsic_index(*names: str) -> np.ndarray:
    """Positions of the named intrinsics, e.g. ``intrinsic_index("rho", "sigma")`` is ``TILT``."""
    unknown = [n for n in names if n not in INTRINSIC_NAMES]
    if unknown:
        raise ValueError(f"unknown intrinsic {unknown[0]!r}; the intrinsics are {', '.join(INTRINSIC_NAMES)}")
    return np.array([INTRINSIC_NAMES.index(n) for n in names], int)


def intrinsic_mask(*names: str) -> np.ndarray:
    """A boolean mask over ``INTRINSIC_NAMES``, True for the named ones (the free parameters)."""
    mask = np.zeros(N_INTRINSICS, bool)
    mask[intrinsic_index(*names)] = True
    return mask


def parameter_names(view_ids) -> list[str]:
    """Names of the whole parameter vector: the intrinsics, then ``rx[view] ... tz[view]`` per view."""
    return list(INTRINSIC_NAMES) + [f"{p}[{v}]" for v in view_ids for p in POSE_NAMES]
