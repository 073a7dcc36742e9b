"""The parameter layout: lens models, the order of their parameters and its named groups.

A lens model (:class:`LensModel`, as COLMAP's camera models) is a subset of OpenCV's tilted model
(docs/model.md section 2), always in the canonical order ``LENS_PARAMETER_NAMES`` (units in brackets)::

    lambda [mm], u0 [px], v0 [px],                          focal length, centre of distortion
    k1 [mm^-2], k2 [mm^-4], k3 [mm^-6],                     radial numerator
    k4 [mm^-2], k5 [mm^-4], k6 [mm^-6],                     rational denominator
    p1 [mm^-1], p2 [mm^-1],                                 tangential (decentering)
    s1 [mm^-1], s2 [mm^-3], s3 [mm^-1], s4 [mm^-3],         thin prism
    rho [rad], sigma [rad]                                  sensor tilt

The distortion acts on the ideal frontal point in mm (``lambda`` times OpenCV's normalised coordinate),
so OpenCV's dimensionless coefficient is ``k1 lambda^2``, ``p1 lambda``, ``s2 lambda^3`` and so on
(:func:`tiltcal.model.camera.to_opencv`). Code names groups, never positions: ``model.focal_length_idxs``,
``cod_idxs``, ``radial_idxs``, ``tangential_idxs``, ``prism_idxs``, ``tilt_idxs``.

A model's name is its radial part, ``k1``, ``k2``, ``k3`` or ``rational`` (k1-k6), then any of
``+tangential``, ``+prism``, ``+tilt``: ``k2+tilt`` is the paper's model (``DEFAULT_MODEL``), ``k2``
Tsai's, ``rational+tangential+prism+tilt`` every coefficient OpenCV has.

The refinement's parameter vector is ``[the model's parameters | pose of view 0 | pose of view 1 |
...]`` (docs/model.md section 5), each pose ``rx, ry, rz`` (Rodrigues vector, rad), ``tx, ty, tz`` (mm).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = [
    "LENS_PARAMETER_NAMES",
    "PARAMETER_GROUPS",
    "RADIAL_PARTS",
    "OPTIONAL_PARTS",
    "LensModel",
    "lens_model",
    "DEFAULT_MODEL",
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

LENS_PARAMETER_NAMES = (
    "lambda", "u0", "v0", "k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2", "s1", "s2", "s3", "s4", "rho", "sigma",
)
PARAMETER_GROUPS = {
    "focal_length": ("lambda",),
    "cod": ("u0", "v0"),
    "radial": ("k1", "k2", "k3", "k4", "k5", "k6"),
    "tangential": ("p1", "p2"),
    "prism": ("s1", "s2", "s3", "s4"),
    "tilt": ("rho", "sigma"),
}
RADIAL_PARTS = {"k1": ("k1",), "k2": ("k1", "k2"), "k3": ("k1", "k2", "k3"), "rational": PARAMETER_GROUPS["radial"]}
OPTIONAL_PARTS = ("tangential", "prism", "tilt")  # in the order a model's name lists them


@dataclass(frozen=True)
class LensModel:
    """One lens model: its canonical ``name`` and its parameters, in ``LENS_PARAMETER_NAMES`` order.

    Build it with :func:`lens_model`. Index groups (positions in ``parameter_names``) are named as
    COLMAP's: ``focal_length_idxs``, ``cod_idxs``, ``radial_idxs``, ``tangential_idxs``,
    ``prism_idxs``, ``tilt_idxs``.
    """

    name: str
    parameter_names: tuple[str, ...]

    @property
    def n_parameters(self) -> int:
        return len(self.parameter_names)

    @property
    def radial(self) -> str:
        """The radial part of the name: ``k1``, ``k2``, ``k3`` or ``rational``."""
        return self.name.split("+")[0]

    def has(self, part: str) -> bool:
        """Whether the model has the optional part ``tangential``, ``prism`` or ``tilt``."""
        return part in self.name.split("+")[1:]

    def _group(self, group: str) -> tuple[int, ...]:
        return tuple(i for i, n in enumerate(self.parameter_names) if n in PARAMETER_GROUPS[group])

    focal_length_idxs = property(lambda self: self._group("focal_length"))
    cod_idxs = property(lambda self: self._group("cod"))
    radial_idxs = property(lambda self: self._group("radial"))
    tangential_idxs = property(lambda self: self._group("tangential"))
    prism_idxs = property(lambda self: self._group("prism"))
    tilt_idxs = property(lambda self: self._group("tilt"))

    def index(self, *names: str) -> np.ndarray:
        """Positions of the named parameters in this model's vector."""
        unknown = [n for n in names if n not in self.parameter_names]
        if unknown:
            have = ", ".join(self.parameter_names)
            raise ValueError(f"model {self.name} has no parameter {unknown[0]!r}; it has {have}")
        return np.array([self.parameter_names.index(n) for n in names], int)

    def mask(self, *names: str) -> np.ndarray:
        """A boolean mask over ``parameter_names``, True for the named ones (the free parameters)."""
        mask = np.zeros(self.n_parameters, bool)
        mask[self.index(*names)] = True
        return mask

    @cached_property
    def _canonical(self) -> np.ndarray:
        return np.array([LENS_PARAMETER_NAMES.index(n) for n in self.parameter_names], int)

    def expand(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """The (..., C) values of the model's parameters as (..., 17) in canonical order, ``fill`` elsewhere."""
        values = np.asarray(values, float)
        out = np.full(values.shape[:-1] + (len(LENS_PARAMETER_NAMES),), fill)
        out[..., self._canonical] = values
        return out

    def expand_covariance(self, covariance: np.ndarray) -> np.ndarray:
        """A (C, C) covariance of the model's parameters as (17, 17) in ``LENS_PARAMETER_NAMES`` order, 0 elsewhere."""
        out = np.zeros((len(LENS_PARAMETER_NAMES),) * 2)
        out[np.ix_(self._canonical, self._canonical)] = covariance
        return out

    def select(self, full_values: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`expand`: this model's entries of (..., 17) values."""
        return np.asarray(full_values, float)[..., self._canonical]

    def with_parts(self, **parts: bool) -> LensModel:
        """The same radial part with the optional parts switched: ``m.with_parts(tilt=False)``."""
        unknown = sorted(set(parts) - set(OPTIONAL_PARTS))
        if unknown:
            raise ValueError(f"no optional part {unknown[0]!r}; they are {', '.join(OPTIONAL_PARTS)}")
        have = {p: self.has(p) for p in OPTIONAL_PARTS}
        have.update(parts)
        return lens_model("+".join([self.radial] + [p for p in OPTIONAL_PARTS if have[p]]))


def lens_model(name: str | LensModel) -> LensModel:
    """The :class:`LensModel` of a name such as ``k2+tilt`` or ``rational+tangential+prism+tilt``.

    The parts may come in any order (``tilt+k3`` is ``k3+tilt``); raises ``ValueError`` for an unknown
    or repeated part, or a name without exactly one radial part.
    """
    if isinstance(name, LensModel):
        return name
    parts = [p.strip() for p in str(name).lower().split("+")]
    radial = [p for p in parts if p in RADIAL_PARTS]
    unknown = [p for p in parts if p not in RADIAL_PARTS and p not in OPTIONAL_PARTS]
    if unknown or len(radial) != 1 or len(set(parts)) != len(parts):
        raise ValueError(
            f"unknown lens model {str(name)!r:.60}: a radial part ({', '.join(RADIAL_PARTS)}) and any of "
            f"{', '.join('+' + p for p in OPTIONAL_PARTS)}, e.g. k2+tilt or k3+tangential+tilt"
        )
    optional = [p for p in OPTIONAL_PARTS if p in parts]
    names = set(PARAMETER_GROUPS["focal_length"] + PARAMETER_GROUPS["cod"] + RADIAL_PARTS[radial[0]])
    for p in optional:
        names |= set(PARAMETER_GROUPS[p])
    return LensModel("+".join(radial + optional), tuple(n for n in LENS_PARAMETER_NAMES if n in names))


DEFAULT_MODEL = lens_model("k2+tilt")  # the paper's model: every fit before model selection existed

# The paper's model, by position (the layout of a k2+tilt fit; other models use their ``*_idxs``).
INTRINSIC_NAMES = DEFAULT_MODEL.parameter_names
N_INTRINSICS = len(INTRINSIC_NAMES)
FOCAL_LENGTH = DEFAULT_MODEL.focal_length_idxs  # lambda
COD = DEFAULT_MODEL.cod_idxs  # u0, v0: the centre of distortion
RADIAL = DEFAULT_MODEL.radial_idxs  # k1, k2
TILT = DEFAULT_MODEL.tilt_idxs  # rho, sigma

POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
POSE_SIZE = len(POSE_NAMES)
ROTATION = (0, 1, 2)  # within a pose block
TRANSLATION = (3, 4, 5)
TZ = 5

# the (g)RAC closed form has 7 unknowns up to scale (docs/model.md section 3): 8 points at least
MIN_VIEW_POINTS = 8


def intrinsic_index(*names: str) -> np.ndarray:
    """Positions of the named intrinsics in the paper's model, e.g. ``intrinsic_index("rho", "sigma")`` is ``TILT``."""
    return DEFAULT_MODEL.index(*names)


def intrinsic_mask(*names: str) -> np.ndarray:
    """A boolean mask over ``INTRINSIC_NAMES`` (the paper's model), True for the named ones."""
    return DEFAULT_MODEL.mask(*names)


def parameter_names(view_ids, model: LensModel = DEFAULT_MODEL) -> list[str]:
    """Names of the whole parameter vector: the model's intrinsics, then ``rx[view] ... tz[view]`` per view."""
    return list(model.parameter_names) + [f"{p}[{v}]" for v in view_ids for p in POSE_NAMES]
