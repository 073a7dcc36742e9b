"""Choosing the lens model from the data (docs/model.md section 8).

The criterion is the **leave-one-view-out held-out reprojection error**: calibrate without a view,
refit only that view's pose, measure its residual; summed over the views. It asks what a user needs
(how well the model predicts an image it was not fitted to), needs no noise model, and penalises a
model whose extra terms the data cannot pin down (removing a view then moves them, and the held-out
error grows). It is computed without refitting (:func:`held_out_errors`): at the joint optimum each
view's share of the reduced normal equations of the intrinsics (the poses eliminated) gives the
Gauss-Newton step that removing the view would make and the held-out residual that step leaves, so
the criterion costs one ``(C, C)`` solve per view. ``benchmarks/bench_models.py`` checks it against
refitting.

The choice (:func:`select_model`):

1. **Radial part.** ``k2``, ``k3`` and ``rational``, each with the tangential terms and the tilt (the
   asymmetric terms free, so that the radial choice does not depend on them). Of these the simplest
   (fewest parameters) whose held-out error exceeds the lowest by at most one standard error of the
   difference (over views) is chosen: Breiman's one-standard-error rule, which keeps a term only when it
   predicts held-out views measurably better. The thin prism is not a candidate: it models a tilt of the
   lens elements or the sensor (OpenCV's description), the physics of the tilt itself, and with both the
   tilt and decentering it makes the three indistinguishable (on Zhang's points the tilt-alone and
   decentering-alone frames then differ by 5.5 deg); ask for it by name (``+prism``).
2. **Asymmetric part** (tilt, decentering, both or neither): the nested-model tests of
   :mod:`tiltcal.solve.tilt_evidence` on that radial part.

With fewer than ``MIN_CV_VIEWS`` (3) views, or when removing a view leaves some candidate undetermined
(an infinite held-out error), step 1 uses the Bayesian information criterion
``n ln(RSS / n) + p ln n`` instead (``n`` residuals, ``p`` parameters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.model.parameters import LensModel, lens_model
from tiltcal.solve.identifiability import NEAR_SINGULAR
from tiltcal.solve.refine import Refinement

__all__ = [
    "AUTO",
    "RADIAL_CANDIDATES",
    "MIN_CV_VIEWS",
    "Candidate",
    "ModelSelection",
    "held_out_errors",
    "group_sums",
    "select_radial",
    "radial_models",
]

AUTO = "auto"
RADIAL_CANDIDATES = ("k2", "k3", "rational")
MIN_CV_VIEWS = 3
_ILL_CONDITIONED = 1e-12  # an eigenvalue of the scaled system without a view below this: that view was needed


def held_out_errors(ref: Refinement, view: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
    """Linearised leave-one-view-out held-out sums of squares (V,), px^2, of a converged refinement.

    With ``groups`` (V,) (:func:`tiltcal.solve.view_noise.same_pose_groups`) a whole group of views is
    left out at once, one sum per group (G,): views of one pose share their errors, and one left out
    alone is still in the fit through the others.

    ``view`` (N,) is the view of each point ``ref`` fitted (``ref.residuals_px`` order). With
    ``A_v = U_v - W_v V_v^-1 W_v^T`` and ``b_v = g_v - W_v V_v^-1 g_pv`` view ``v``'s share of the reduced
    normal equations (``S = sum_v A_v`` plus a prior's information), removing the view moves the
    intrinsics by ``d_v = -(S - A_v)^-1 b_v`` (Gauss-Newton; the other views' gradients sum to
    ``-b_v`` at the optimum) and, its pose refitted, leaves the held-out sum of squares
    ``|r_v|^2 - 2 d_v . b_v + d_v^T A_v d_v``. Infinite where ``S - A_v`` is singular: without the
    view the model is not determined. Only the free intrinsics move; every pose is free.
    """
    eq = ref.normal_equations
    _, a, b, s = eq.view_shares(ref.free[: eq.n_intrinsics])
    r2 = np.bincount(view, np.sum(np.asarray(ref.residuals_px, float) ** 2, axis=1), minlength=len(b))
    if groups is not None:
        a, b, r2 = (group_sums(x, groups) for x in (a, b, r2))
    diag = np.diag(s)
    d = np.sqrt(np.where(diag > 0, diag, 1.0))
    with np.errstate(over="ignore", invalid="ignore"):
        rest = (s - a) / np.outer(d, d)  # scaled to unit curvature
    ok = np.all(np.isfinite(rest), axis=(1, 2)) & np.all(diag > 0) & np.all(np.isfinite(s))
    if ok.any():
        top = np.linalg.eigvalsh(s / np.outer(d, d))[-1]
        ok[ok] = np.linalg.eigvalsh(rest[ok])[:, 0] > _ILL_CONDITIONED * top
    step = np.zeros_like(b)
    step[ok] = -np.linalg.solve(rest[ok], (b / d)[ok][..., None])[..., 0] / d
    sse = r2 - 2.0 * np.sum(step * b, axis=1) + np.einsum("vi,vij,vj->v", step, a, step)
    return np.where(ok, np.maximum(sse, r2), np.inf)


def group_sums(x: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """``x`` (V, ...) summed over the views of each group (G, ...), groups numbered ``0..G-1``."""
    out = np.zeros((int(np.max(groups)) + 1,) + np.shape(x)[1:])
    np.add.at(out, np.asarray(groups, int), x)
    return out


@dataclass(frozen=True)
class Candidate:
    """A fitted candidate: its model, refinement, held-out errors per view (px^2) and information criterion."""

    model: LensModel
    refinement: Refinement
    held_out_sse: np.ndarray  # (V,)
    n_points: int

    @property
    def n_parameters(self) -> int:
        return int(np.sum(self.refinement.free))

    @property
    def determined(self) -> bool:
        """The fit converged and the data determine it: no direction the gate calls near-singular."""
        ref = self.refinement
        return bool(ref.converged) and not ref.normal_equations.free(ref.free).null_directions(NEAR_SINGULAR)

    @property
    def cv_rms_px(self) -> float:
        """The held-out RMS (2-D norm) over every point, px."""
        return float(np.sqrt(np.sum(self.held_out_sse) / self.n_points))

    @property
    def rss(self) -> float:
        return float(np.sum(self.refinement.residuals_px**2))

    @property
    def bic(self) -> float:
        """``n ln(RSS / n) + p ln n`` over the ``n = 2 N`` residual components."""
        n = 2 * self.n_points
        return float(n * np.log(max(self.rss, 1e-300) / n) + self.n_parameters * np.log(n))

    def record(self) -> dict:
        return {
            "model": self.model.name,
            "n_parameters": int(self.model.n_parameters),  # of the lens (the poses are common to every candidate)
            "rms_px": float(self.refinement.rms_px),
            "cv_rms_px": self.cv_rms_px if np.isfinite(self.cv_rms_px) else None,
            "bic": self.bic,
            "determined": self.determined,
        }


@dataclass(frozen=True)
class ModelSelection:
    """How ``model="auto"`` chose: every candidate fitted, the criterion that decided, the model chosen."""

    candidates: tuple[Candidate, ...]
    criterion: str  # "cross-validation" or "bic"
    radial: LensModel  # the radial step's choice (with the asymmetric terms free)
    chosen: LensModel  # the final model, asymmetric part from the tilt evidence

    def record(self) -> dict:
        """The JSON-ready ``model_selection`` of the calibration file."""
        return {
            "criterion": {
                "cross-validation": "leave-one-view-out held-out RMS (linearised), one-standard-error rule",
                "bic": "Bayesian information criterion (fewer than 3 views, or a view the fit cannot do without)",
            }[self.criterion],
            "radial_choice": self.radial.name,
            "chosen": self.chosen.name,
            "candidates": [dict(c.record(), chosen=c.model == self.chosen) for c in self.candidates],
        }


def select_radial(candidates: list[Candidate]) -> tuple[Candidate, str]:
    """The radial step (module docstring): ``(chosen candidate, criterion)`` among ``candidates``.

    A candidate the data do not determine (:attr:`Candidate.determined`: a direction the acceptance gate
    would refuse as near-singular) is never chosen while another is determined. When none is (the
    tilt and decentering of every candidate trade along one valley, as in a 2.5-D capture of a few
    placements), the rule runs on them all: the asymmetric step that follows fits the radial part
    chosen without the terms the data cannot separate, and the gate judges the final model (before,
    the first candidate, the outlier screen's ``k3``, was taken whatever the held-out errors said).
    """
    n_views = len(candidates[0].held_out_sse)
    candidates = [c for c in candidates if c.determined] or candidates
    by_size = sorted(candidates, key=lambda c: c.n_parameters)
    if n_views >= MIN_CV_VIEWS and all(np.all(np.isfinite(c.held_out_sse)) for c in candidates):
        best = min(candidates, key=lambda c: float(np.sum(c.held_out_sse)))
        for c in by_size:  # the simplest within one standard error of the best
            diff = c.held_out_sse - best.held_out_sse
            if np.sum(diff) <= np.sqrt(n_views) * np.std(diff, ddof=1):
                return c, "cross-validation"
        return best, "cross-validation"
    return min(by_size, key=lambda c: c.bic), "bic"


def radial_models(tilted: bool) -> list[LensModel]:
    """The radial step's first candidates: each radial part with the tangential terms (and the tilt)."""
    return [lens_model(r + "+tangential" + ("+tilt" if tilted else "")) for r in RADIAL_CANDIDATES]
