"""Is the tilt real? Nested-model tests of a sensor tilt against decentering (docs/model.md section 8).

A small sensor tilt and decentering (OpenCV's tangential ``p1, p2``) both bend the image
asymmetrically: to first order a tilt is a shift of the principal point and a turn of the camera
frame (absorbed by the centre and the poses), to second order a keystone ``(x^2, x y) tau / lambda``,
while ``p2`` gives ``(3 x^2 + y^2, 2 x y)``. They differ by a term that grows towards the image
corners, so views that fill the image tell them apart, and views of its middle cannot.

Four fits share the radial part ``R`` of the chosen model: ``R`` (neither), ``R+tilt``, ``R+tangential``
(decentering) and ``R+tangential+tilt`` (both). Each test compares a model with the one nested in
it that lacks two parameters, by the F statistic ``F = ((RSS_0 - RSS_1) / 2) / s^2`` with
``s^2 = RSS_both / (n - p_both)`` (``n`` residual components, ``p`` parameters of the richest fit),
whose null distribution ``F(2, d)`` has the exact tail ``P(F > f) = (1 + 2 f / d)^(-d/2)``:

* tilt beyond decentering (both against decentering) and decentering beyond tilt (both against tilt);
* tilt against neither and decentering against neither.

A test is significant when ``p < ALPHA`` (1e-4) *and*, with ``MIN_CV_VIEWS`` views or more, the richer
model also predicts held-out views better: its leave-one-view-out held-out error
(:func:`tiltcal.solve.model_selection.held_out_errors`, summed over views) is lower. The F test assumes
independent residuals; a corner detector's errors are
correlated within an image (on OpenCV's sample images alternate border corners move together), which
makes it overconfident, while the views are independent: a term that fits one image's correlated
errors does not predict the others. The verdict: both beyond-tests significant,
``"both"``; one of them, ``"tilt"`` or ``"decentering"``; neither of them but a test against neither,
``"indistinguishable"`` (either explains the data, the data cannot say which); none, ``"neither"``.
The calibration then uses the verdict's model, and ``"both"`` for ``"indistinguishable"``.

**The verdict under correlated errors.** The F test counts every corner as independent. Corner errors are
correlated within an image, and video stills of one pose share theirs: on the video stills of
``benchmarks/bench_coverage.py`` (12 poses x 8 frames) the plain test called a frontal sensor tilted and
decentered in 9 of 30 captures. So each test is also run cluster-robustly (:func:`correlation_factor`):
``F`` divided by how much the correlation widens the two extra parameters' covariance (when it does beyond
chance), referred to ``F(2, G - 1)`` over the ``G`` distinct poses
(:func:`tiltcal.solve.view_noise.same_pose_groups`), and
the held-out errors leave out a pose's views together. A test is significant only when both versions
are. When neither tilt nor decentering is confirmed against neither so, but one passes the plain test and
predicts the held-out views better by more than a standard error of the gain (:attr:`NestedTest.predicts`:
OpenCV's left sample camera, whose corner errors are 3-6 times more correlated within an image than
independent ones, with a 5 % lower held-out error), the verdict is ``indistinguishable``: an asymmetric term
is kept in the model (``both``) without a claim that the sensor is tilted. With fewer than
``MIN_CLUSTER_VIEWS`` (5) poses the robust version has too few degrees of freedom to
detect anything (with 3 it dropped a 4 degree tilt) and only the plain test runs.

**Sigmas.** The sigmas are those of the verdict's model, conditional on it (plus the widening for
correlated errors and, where the cost is not quadratic, the profile: :mod:`tiltcal.solve.profile`), with one
addition: a term the verdict dropped on ambiguous evidence, its test's ``p`` below ``AMBIGUOUS_P`` (0.1),
adds ``d d^T`` to the covariance, ``d`` the difference its fit makes to the model's parameters (a bias the
data lean towards: on flat boards a decentering dropped at p = 0.06 turns the camera frame by 1.5 deg
against a conditional sigma of 0.07 deg). The sigmas are not averaged over the four explanations:
Akaike-weighted averaging widened the sigmas of a plain or tilted lens 3-7 times (a two-parameter
extension the data do not need keeps about a quarter of the weight, and its valley is wide). What no rule
can do: a decentering the data cannot detect (on ``bench_coverage``'s lens with both, its test gave p =
0.08-0.84) still moves the tilt of a model without it along the valley, by several of its conditional
sigmas, and nothing in the data says by how much. So the ``tilt`` sentence says that its sigmas assume no
decentering and gives the tilt with decentering free (``tilt_with_decentering_deg``); ``--model
k2+tangential+tilt`` gives the sigmas that hold either way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.model.parameters import LensModel
from tiltcal.model.rotations import left_jacobian, matrix_to_rodrigues, nearest_rotation, rodrigues
from tiltcal.solve.model_selection import MIN_CV_VIEWS
from tiltcal.solve.refine import Refinement
from tiltcal.solve.view_noise import MIN_CLUSTER_VIEWS, cluster_ratios, inflation, sandwich, significant, widened

__all__ = [
    "ALPHA",
    "AMBIGUOUS_P",
    "VERDICTS",
    "NestedTest",
    "TiltEvidence",
    "tilt_evidence",
    "evidence_models",
    "noise_variance",
]

ALPHA = 1e-4
AMBIGUOUS_P = 0.1  # a term dropped with its test below this: the data lean to it, and the sigmas cover it
NOISE_FLOOR_PX = 1e-9  # a residual scale below this (noise-free data) is rounding: the tests use this instead
VERDICTS = ("tilt", "decentering", "both", "neither", "indistinguishable")
_HOW_TO_SEPARATE = "add views whose target reaches the corners and edges of the image, where the two differ most"


def evidence_models(radial: LensModel) -> dict[str, LensModel]:
    """The four models of the tests on the radial part of ``radial`` (its prism kept, tilt and tangential switched)."""
    return {
        "neither": radial.with_parts(tilt=False, tangential=False),
        "tilt": radial.with_parts(tilt=True, tangential=False),
        "decentering": radial.with_parts(tilt=False, tangential=True),
        "both": radial.with_parts(tilt=True, tangential=True),
    }


@dataclass(frozen=True)
class NestedTest:
    """One F test of ``alternative`` against the ``null`` model nested in it (two parameters fewer)."""

    name: str
    null: str
    alternative: str
    f: float
    dof: tuple[int, int]
    p_value: float
    held_out_gain: float | None = None  # sum over views of held-out SSE_null - SSE_alternative, px^2
    held_out_se: float | None = None  # its standard error over views
    robust_p_value: float = 0.0  # the test again, its statistic over the correlation factor (robust_test)
    correlation_factor: float = 1.0

    @property
    def generalises(self) -> bool:
        """The richer model predicts held-out views better (True without enough views to tell)."""
        return self.held_out_gain is None or self.held_out_gain > 0.0

    @property
    def predicts(self) -> bool:
        """Beyond chance by the plain test, and the held-out views gain more than one standard error: the richer
        model predicts measurably better where the robust test cannot confirm it (module docstring)."""
        return (
            self.p_value < ALPHA and self.held_out_gain is not None and self.held_out_se is not None
            and self.held_out_gain > self.held_out_se
        )

    @property
    def significant(self) -> bool:
        """Beyond chance by the F test and by its cluster-robust version, and predicting held-out views better."""
        return self.p_value < ALPHA and self.robust_p_value < ALPHA and self.generalises

    def record(self) -> dict:
        return {
            "test": self.name,
            "null_model": self.null,
            "model": self.alternative,
            "f": float(self.f),
            "dof": [int(self.dof[0]), int(self.dof[1])],
            "p_value": float(self.p_value),
            "held_out_gain_px2": self.held_out_gain,
            "held_out_se_px2": self.held_out_se,
            "robust_p_value": float(self.robust_p_value),
            "correlation_factor": float(self.correlation_factor),
            "significant": bool(self.significant),
        }


@dataclass(frozen=True)
class TiltEvidence:
    """The tests, the verdict and what they mean (module docstring); angles in degrees."""

    verdict: str
    tests: tuple[NestedTest, ...]
    models: dict  # verdict name -> LensModel
    rms_px: dict  # verdict name -> RMS of its fit
    tilt_deg: float  # of the verdict's model (0 when it has no tilt)
    tilt_sigma_deg: float
    frame_difference_deg: float  # between the camera frames of the tilt-only and decentering-only fits
    frame_sigma_deg: float  # median over views of the orientation's largest one-sigma, verdict's fit
    weights: dict | None = None  # evidence name -> Akaike weight of its fit (reported, not used in the sigmas)
    tilt_if_decentered: tuple[float, float] | None = None  # the both fit's tilt and its sigma, degrees
    distortion_z: float | None = None  # set by without_distortion: the radial terms' distance from 0, sigmas
    both_free: bool = False  # set by with_both_free: indistinguishable, and the both model leaves a direction free

    @property
    def model(self) -> LensModel:
        """The model the calibration uses: the verdict's (``both`` if indistinguishable, frontal without distortion)."""
        if self.distortion_z is not None:
            significant = self.test("decentering against neither").significant
            return self.models["decentering" if significant else "neither"]
        if self.verdict == "indistinguishable":
            return self.models["tilt" if self.both_free else "both"]
        return self.models[self.verdict]

    def with_both_free(self) -> TiltEvidence:
        """The evidence when tilt and decentering are indistinguishable and the model with both leaves a combination
        of parameters free (near-singular: a narrow field, weak distortion): :attr:`model` is then the tilt-only
        one, and :meth:`ambiguous` gives its sigmas the decentering-only explanation's change (a degenerate
        candidate dropped, not the calibration refused: issue 23)."""
        return replace(self, both_free=True)

    def without_distortion(self, distortion_z: float) -> TiltEvidence:
        """The evidence when the radial distortion is not measurable (``distortion_z`` sigmas from 0).

        A tilt is then a homography of the frontal image (a turn of the camera frame and a shift of the principal
        point) and cannot be identified: the verdict is ``indistinguishable`` and :attr:`model` the frontal one
        (with decentering when its test against neither is significant), its principal point from perspective.
        """
        return replace(self, verdict="indistinguishable", distortion_z=float(distortion_z), tilt_deg=0.0,
                       tilt_sigma_deg=0.0)

    def with_sigmas(self, final: Refinement, intrinsic: np.ndarray, pose: np.ndarray) -> TiltEvidence:
        """The evidence with the tilt's and the frame's sigmas from the calibration's covariances (what is reported).

        ``intrinsic`` (C, C) of ``final``'s model and ``pose`` (V, 6, 6): the sentence's sigmas are the table's.
        """
        tilt, tilt_sigma = _tilt_deg(final, intrinsic) if final.model.has("tilt") else (0.0, 0.0)
        return replace(self, tilt_deg=tilt, tilt_sigma_deg=tilt_sigma, frame_sigma_deg=frame_sigma_deg(final, pose))

    def ambiguous(self) -> tuple[str, ...]:
        """The explanations whose term the verdict dropped on ambiguous evidence: its test below ``AMBIGUOUS_P``.

        ``"both"`` for a ``tilt`` or ``decentering`` verdict, ``"tilt"`` and/or ``"decentering"`` for ``neither``
        (module docstring, Sigmas).
        """
        if self.distortion_z is not None:  # no tilt to drop: it is not identifiable
            frontal = self.model == self.models["neither"]
            dropped = (("decentering against neither", "decentering"),) if frontal else ()
            tests = [(fit, self.test(name)) for name, fit in dropped]
            return tuple(fit for fit, t in tests if max(t.p_value, t.robust_p_value) < AMBIGUOUS_P)
        if self.verdict == "indistinguishable" and self.both_free:
            return ("decentering",)
        dropped = {
            "tilt": (("decentering beyond tilt", "both"),),
            "decentering": (("tilt beyond decentering", "both"),),
            "neither": (("tilt against neither", "tilt"), ("decentering against neither", "decentering")),
        }.get(self.verdict, ())
        tests = [(fit, self.test(name)) for name, fit in dropped]
        return tuple(fit for fit, t in tests if max(t.p_value, t.robust_p_value) < AMBIGUOUS_P)

    def test(self, name: str) -> NestedTest:
        return next(t for t in self.tests if t.name == name)

    def missing(self, model: LensModel, alpha: float = ALPHA) -> str | None:
        """What the data show beyond chance (:attr:`NestedTest.significant`) that ``model`` lacks, as a phrase, or
        None: decentering beyond a tilt for a model without the tangential terms, a tilt beyond decentering for
        one without the tilt (or the thin prism, which models one), either against neither for a frontal model
        without decentering. A model asked by name that lacks it is biased by what it lacks: ``k2+tilt`` on a
        decentered lens (p1 8e-4) gave u0, v0 9-12 sigma off on 15 planar views and 65-83 on 11 2.5-D ones,
        with residuals that look like noise (the tilt absorbs the rest). ``alpha`` is the level of both the plain
        and the cluster-robust test (default ``ALPHA``); a p-value of the message is the robust one when it is the
        larger."""
        has_tilt, has_decentering = model.has("tilt") or model.has("prism"), model.has("tangential")
        beyond_t, beyond_d = self.test("tilt beyond decentering"), self.test("decentering beyond tilt")

        def shows(t: NestedTest) -> bool:
            return t.p_value < alpha and t.robust_p_value < alpha and t.generalises

        def p(t: NestedTest) -> float:
            return max(t.p_value, t.robust_p_value)

        if shows(beyond_d) and not has_decentering:
            return f"decentering beyond a sensor tilt (p = {p(beyond_d):.2g})"
        if shows(beyond_t) and not has_tilt:
            return f"a sensor tilt beyond decentering (p = {p(beyond_t):.2g})"
        against = [self.test("tilt against neither"), self.test("decentering against neither")]
        shown = [t for t in against if shows(t)]
        if shown and not (has_tilt or has_decentering):
            return f"a sensor tilt or decentering (p = {min(p(t) for t in shown):.2g} against neither)"
        return None

    @property
    def sentence(self) -> str:
        """The verdict in one plain sentence (what ``tiltcal calibrate`` prints on stderr), with what it fixes."""
        return self._sentence(consequence=True)

    @property
    def finding(self) -> str:
        """The sentence about the data alone, without what the verdict's model fixes at 0.

        For a calibration of another model (asked by name, or with a tilt prior), whose own parameters
        the "fixed at 0" of :attr:`sentence` would misdescribe.
        """
        return self._sentence(consequence=False)

    def _ambiguity(self) -> str:
        """What the sigmas hold of a term dropped on ambiguous evidence, for a sentence (or nothing)."""
        terms = {"tilt": "a tilt", "decentering": "decentering", "both": "a tilt"}
        if self.verdict == "tilt":
            terms["both"] = "decentering"
        dropped = " or ".join(terms[k] for k in self.ambiguous())
        if not dropped:
            return ""
        return f", but {dropped} is not ruled out (p < {AMBIGUOUS_P:g}): the sigmas include the change it would make"

    def _sentence(self, consequence: bool) -> str:
        if self.distortion_z is not None:
            return (f"without measurable radial distortion ({self.distortion_z:.1f} sigma from 0) a sensor tilt is "
                    "not identifiable (it is a turn of the camera frame and a shift of the principal point)"
                    + ("; the frontal model is used, its principal point from perspective: a tilt, if there is one, "
                       "is in u0, v0 and the poses, and the projection is exact" if consequence else ""))
        beyond_t, beyond_d = self.test("tilt beyond decentering"), self.test("decentering beyond tilt")
        only_t, only_d = self.test("tilt against neither"), self.test("decentering against neither")
        tilt = f"{self.tilt_deg:.2f} +- {_sig(self.tilt_sigma_deg)} deg"
        if self.verdict == "tilt":
            found = f"the data show a sensor tilt of {tilt}; decentering is {_not_shown(beyond_d)} beyond it"
            if not consequence:
                return found
            free = "" if self.tilt_if_decentered is None else (
                f" (with decentering free the tilt is {self.tilt_if_decentered[0]:.2f} deg)"
            )
            if "both" in self.ambiguous():
                return (f"{found} but not ruled out (p < {AMBIGUOUS_P:g}): the sigmas include the change it would "
                        f"make{free}")
            return f"{found}, and the sigmas assume there is none{free}"
        if self.verdict == "decentering":
            return (f"the data show decentering, not a sensor tilt (a tilt adds nothing beyond it: p = "
                    f"{beyond_t.p_value:.2g})" + (f"; the tilt is fixed at 0{self._ambiguity()}" if consequence else "")
                    )
        if self.verdict == "both":
            return (f"the data show a sensor tilt of {tilt} and decentering, each beyond the other (p = "
                    f"{beyond_t.p_value:.2g} and {beyond_d.p_value:.2g})")
        if self.verdict == "neither":
            return (f"the data show neither a sensor tilt (p = {only_t.p_value:.2g}) nor decentering (p = "
                    f"{only_d.p_value:.2g})" + (f"; both are fixed at 0{self._ambiguity()}" if consequence else ""))
        if self.both_free:
            return (f"tilt and decentering cannot be told apart with these views (either explains the data), and "
                    f"estimating both leaves a combination free; the tilt ({tilt}) is estimated"
                    + (", the decentering fixed at 0, and the sigmas include the change the decentering-only "
                       f"explanation would make ({self.frame_difference_deg:.2g} deg of the camera frame); to "
                       f"separate them, {_HOW_TO_SEPARATE}" if consequence else ""))
        return (f"tilt and decentering cannot be told apart with these views (either explains the data, neither "
                f"adds to the other); both are estimated, so the tilt ({tilt}) and the camera frame's orientation "
                f"(+- {self.frame_sigma_deg:.2g} deg) carry the {self.frame_difference_deg:.2g} deg between the two "
                f"explanations; to separate them, {_HOW_TO_SEPARATE}")

    def record(self) -> dict:
        """The JSON-ready ``tilt_evidence`` of the calibration file."""
        return {
            "verdict": self.verdict,
            "sentence": self.sentence,
            "alpha": ALPHA,
            "model": self.model.name,
            "models": {k: {"model": m.name, "rms_px": float(self.rms_px[k])} for k, m in self.models.items()},
            "tests": [t.record() for t in self.tests],
            "tilt_deg": float(self.tilt_deg),
            "tilt_sigma_deg": float(self.tilt_sigma_deg),
            "frame_difference_deg": float(self.frame_difference_deg),
            "frame_sigma_deg": float(self.frame_sigma_deg),
            "weights": {k: float(w) for k, w in (self.weights or {}).items()},
            "tilt_with_decentering_deg": None if self.tilt_if_decentered is None else list(self.tilt_if_decentered),
            "radial_distortion_z": self.distortion_z,
            "both_free": bool(self.both_free),
        }


def _not_shown(test: NestedTest) -> str:
    """Why a test's term is not in the verdict, for a sentence: not detected, or detected but not confirmed."""
    if test.p_value >= ALPHA:
        return f"not detected (p = {test.p_value:.2g})"
    if test.robust_p_value >= ALPHA:
        return (f"not confirmed (p = {test.p_value:.2g}, but {test.robust_p_value:.2g} with the errors' correlation "
                "within views counted)")
    return f"not confirmed (p = {test.p_value:.2g}, but it does not predict held-out views better)"


def _sig(sigma_deg: float) -> str:
    """A tilt's sigma with two decimals, or two significant digits when smaller (never "+- 0.00")."""
    return f"{sigma_deg:.2f}" if sigma_deg >= 0.01 or sigma_deg == 0 else f"{sigma_deg:.2g}"


def f_tail(f: float, q: int, dof: int) -> float:
    """``P(F(q, dof) > f)`` for ``q = 2``: exactly ``(1 + 2 f / dof)^(-dof / 2)``."""
    return float((1.0 + q * max(f, 0.0) / max(dof, 1)) ** (-max(dof, 1) / 2.0))


def correlation_factor(null: Refinement, alt: Refinement, groups: np.ndarray | None) -> tuple[float, int]:
    """``(kappa, G)``: how much the errors' correlation within views widens the two extra parameters' covariance.

    With ``R`` the cluster-robust covariance of ``alt``'s intrinsics over the groups of views ``groups`` (each
    view its own when None) and ``E`` its expectation under independent errors
    (:func:`tiltcal.solve.view_noise.sandwich`), ``kappa`` is the larger of ``tr(E^-1 R) / 2`` over the two
    parameters ``null`` lacks and the mean over every intrinsic of ``R_ii / E_ii``: the first alone, from
    ``G - 1`` degrees of freedom, is noisy (on video stills of 12 poses x 8 frames it gave 2.5 where the
    frames' shared errors make 8), the second pools the evidence. ``kappa`` is 1 (the errors taken as
    independent) unless the pooled ratio exceeds 1 beyond chance (:func:`tiltcal.solve.view_noise.significant`,
    the rule that widens the sigmas), and with fewer than ``MIN_CLUSTER_VIEWS`` groups.
    """
    n_groups = alt.normal_equations.n_views if groups is None else int(np.max(groups)) + 1
    extra = [i for i, n in enumerate(alt.model.parameter_names) if n not in null.model.parameter_names]
    if n_groups < MIN_CLUSTER_VIEWS or len(extra) != 2:
        return 1.0, n_groups
    idx, robust, expected = sandwich(alt, groups)
    pos = [int(np.searchsorted(idx, i)) for i in extra]
    if not all(p < len(idx) and idx[p] == i for p, i in zip(pos, extra)):
        return 1.0, n_groups
    s2 = alt.parameter_covariance.noise_variance
    with np.errstate(divide="ignore", invalid="ignore"):
        pooled = float(np.nanmean(np.diag(robust) / (s2 * np.diag(expected))))
        own = float(np.trace(np.linalg.pinv(expected[np.ix_(pos, pos)] * s2) @ robust[np.ix_(pos, pos)])) / 2.0
    if not (np.isfinite(pooled) and significant(np.array([pooled]), n_groups)[0]):
        return 1.0, n_groups  # no evidence of correlation beyond chance: the plain test stands
    return max(pooled, own if np.isfinite(own) else 0.0), n_groups


def f_test(
    name: str, null: Refinement, alt: Refinement, noise_variance: float, dof: int, held_out=None, groups=None
) -> NestedTest:
    """``F = ((RSS_null - RSS_alt) / 2) / s^2`` and its exact ``F(2, dof)`` tail probability.

    ``held_out`` ``(null's, alternative's)`` held-out sums of squares per view (V,), optional: the gain
    and its standard error over views (module docstring); infinite or fewer than ``MIN_CV_VIEWS``, none.
    The robust version divides ``F`` by :func:`correlation_factor` over the groups of views ``groups`` and
    refers it to ``F(2, G - 1)``: the views (the poses), not the corners, are the independent units.
    """
    q = int(np.sum(alt.free)) - int(np.sum(null.free))
    if q != 2:
        raise ValueError(f"{alt.model.name} must have two parameters more than {null.model.name}, not {q}")
    drop = float(np.sum(null.residuals_px**2) - np.sum(alt.residuals_px**2))
    f = max(drop, 0.0) / q / max(noise_variance, 1e-300)
    gain = se = None
    if held_out is not None and len(held_out[0]) >= MIN_CV_VIEWS and np.all(np.isfinite(held_out)):
        diff = np.asarray(held_out[0]) - np.asarray(held_out[1])
        gain, se = float(np.sum(diff)), float(np.sqrt(len(diff)) * np.std(diff, ddof=1))
    kappa, n_groups = correlation_factor(null, alt, groups)
    robust = f_tail(f / kappa, q, n_groups - 1) if kappa > 1.0 else f_tail(f, q, dof)
    return NestedTest(name, null.model.name, alt.model.name, f, (q, dof), f_tail(f, q, dof), gain, se, robust, kappa)


def noise_variance(ref: Refinement) -> tuple[float, int]:
    """``(s^2, d)``: a fit's residual variance over its ``d = n - p`` degrees of freedom (``n`` residual
    components), at least ``NOISE_FLOOR_PX^2``: on noise-free data rounding is no evidence."""
    dof = max(2 * len(ref.residuals_px) - int(np.sum(ref.free)), 1)
    return max(float(np.sum(ref.residuals_px**2)) / dof, NOISE_FLOOR_PX**2), dof


def tilt_evidence(
    fits: dict[str, Refinement], held_out: dict[str, np.ndarray] | None = None, groups: np.ndarray | None = None
) -> TiltEvidence:
    """The evidence from the four fits (keys of :func:`evidence_models`), each on the same points.

    ``held_out``: each fit's held-out sums of squares per view (or per group), by the same keys (optional);
    ``groups`` (V,) the views of one pose (:func:`tiltcal.solve.view_noise.same_pose_groups`).
    """
    s2, dof = noise_variance(fits["both"])
    pairs = (
        ("tilt beyond decentering", "decentering", "both"),
        ("decentering beyond tilt", "tilt", "both"),
        ("tilt against neither", "neither", "tilt"),
        ("decentering against neither", "neither", "decentering"),
    )
    tests = tuple(
        f_test(name, fits[a], fits[b], s2, dof, None if held_out is None else (held_out[a], held_out[b]), groups)
        for name, a, b in pairs
    )
    t, d = tests[0].significant, tests[1].significant
    if t and d:
        verdict = "both"
    elif t or d:
        verdict = "tilt" if t else "decentering"
    else:
        verdict = "indistinguishable" if any(t.significant or t.predicts for t in tests[2:]) else "neither"
    used = fits["both" if verdict == "indistinguishable" else verdict]
    tilt, tilt_sigma = _tilt_deg(used, _widened(used, groups))
    aic = {k: float(np.sum(r.residuals_px**2)) / s2 + 2 * int(np.sum(r.free)) for k, r in fits.items()}
    low = min(aic.values())
    raw = {k: np.exp(-0.5 * (a - low)) for k, a in aic.items()}
    weights = {k: float(w / sum(raw.values())) for k, w in raw.items()}
    return TiltEvidence(
        verdict,
        tests,
        {k: r.model for k, r in fits.items()},
        {k: float(r.rms_px) for k, r in fits.items()},
        tilt,
        tilt_sigma,
        frame_difference_deg(fits["tilt"], fits["decentering"]),
        frame_sigma_deg(used),
        weights,
        _tilt_deg(fits["both"], _widened(fits["both"], groups)),
    )


def _widened(ref: Refinement, groups: np.ndarray | None) -> np.ndarray:
    """``ref``'s intrinsic covariance widened for errors correlated within views (each variance times its
    :func:`~tiltcal.solve.view_noise.inflation`): the sentence's tilt sigma of a model that is not the calibration's
    (a model asked by name; the calibration's own are replaced by its table's). Unwidened, a tilt-only fit's read
    4.88 +- 0.007 deg where the calibration's said +- 0.11 (2.5-D views with smooth errors per image)."""
    n_groups = ref.normal_equations.n_views if groups is None else int(np.max(groups)) + 1
    return widened(ref.intrinsic_covariance, inflation(np.nan_to_num(cluster_ratios(ref, groups), nan=1.0), n_groups))


def _tilt_deg(ref: Refinement, covariance: np.ndarray | None = None) -> tuple[float, float]:
    """The tilt angle ``acos(r33)`` of a fit and its one-sigma (delta method), degrees; 0, 0 without a tilt.

    ``covariance`` (C, C) replaces the fit's own.
    """
    if not ref.model.has("tilt"):
        return 0.0, 0.0
    rho, sigma = ref.intrinsics.rho, ref.intrinsics.sigma
    angle = float(np.arccos(np.clip(np.cos(rho) * np.cos(sigma), -1.0, 1.0)))
    idx = list(ref.model.tilt_idxs)
    full = ref.intrinsic_covariance if covariance is None else np.asarray(covariance, float)
    cov = full[np.ix_(idx, idx)]
    if angle < 1e-9:  # at 0 the angle is |(rho, sigma)|: its sigma is the covariance's largest
        return 0.0, float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0))))
    s = np.sin(angle)
    grad = np.array([np.sin(rho) * np.cos(sigma), np.cos(rho) * np.sin(sigma)]) / s
    return float(np.degrees(angle)), float(np.degrees(np.sqrt(max(grad @ cov @ grad, 0.0))))


def frame_difference_deg(a: Refinement, b: Refinement) -> float:
    """The angle of the rotation between two fits' camera frames (the chordal mean over views of ``S_a S_b^T``)."""
    ra = rodrigues(np.array([p.rvec for p in a.poses]))
    rb = rodrigues(np.array([p.rvec for p in b.poses]))
    mean = nearest_rotation(np.sum(ra @ rb.transpose(0, 2, 1), axis=0))
    return float(np.degrees(np.linalg.norm(matrix_to_rodrigues(mean))))


def frame_sigma_deg(ref: Refinement, pose_covariance: np.ndarray | None = None) -> float:
    """Median over views of the largest one-sigma of the camera frame's orientation (rotation angle), degrees.

    ``pose_covariance`` (V, 6, 6) replaces the fit's own poses' covariance.
    """
    rvec = np.array([p.rvec for p in ref.poses])
    cov = (ref.parameter_covariance.pose() if pose_covariance is None else np.asarray(pose_covariance))[:, :3, :3]
    jl = left_jacobian(rvec)  # a change of rvec turns the frame by J_l drvec
    if not np.all(np.isfinite(cov)):
        return float("inf")
    top = np.sqrt(np.maximum(np.linalg.eigvalsh(jl @ cov @ jl.transpose(0, 2, 1))[:, -1], 0.0))
    return float(np.degrees(np.median(top)))
