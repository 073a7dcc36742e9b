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

**Sigmas over the four explanations.** The linearised covariance of the chosen fit need not span
the others the data allow: tilt and decentering trade along a curved valley (on Zhang's points the
tilt-alone and decentering-alone frames differ where the fit's own orientation sigma is smaller), and
on flat boards a decentering at p = 0.06 beyond a tilt, dropped by the verdict, turns the camera frame by
1.5 deg against a linearised sigma of 0.07 deg. So with ``model="auto"`` the sigmas are averaged over the
four fits (model averaging, Burnham & Anderson): each has the Akaike weight
``w_m ~ exp(-AIC_m / 2)``, ``AIC_m = RSS_m / s^2 + 2 p_m``, and the covariance about the final fit gains
``sum_m w_m d_m d_m^T`` (``d_m`` the difference of fit ``m`` from the final one, parameter by parameter,
0 for a parameter it lacks): :class:`ModelSpread`. A fit the data reject gets a weight of about 0; a
term that the data cannot rule out widens the sigmas by the movement it causes. A model asked by name
keeps the sigmas conditional on it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.model.parameters import LensModel
from tiltcal.model.rotations import left_jacobian, matrix_to_rodrigues, nearest_rotation, rodrigues
from tiltcal.solve.model_selection import MIN_CV_VIEWS
from tiltcal.solve.refine import Refinement

__all__ = [
    "ALPHA",
    "VERDICTS",
    "NestedTest",
    "TiltEvidence",
    "ModelSpread",
    "tilt_evidence",
    "evidence_models",
    "noise_variance",
]

ALPHA = 1e-4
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

    @property
    def generalises(self) -> bool:
        """The richer model predicts held-out views better (True without enough views to tell)."""
        return self.held_out_gain is None or self.held_out_gain > 0.0

    @property
    def significant(self) -> bool:
        return self.p_value < ALPHA and self.generalises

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
    weights: dict | None = None  # evidence name -> Akaike weight of its fit (module docstring)

    @property
    def model(self) -> LensModel:
        """The model the calibration uses: the verdict's (``both`` when indistinguishable)."""
        return self.models["both" if self.verdict == "indistinguishable" else self.verdict]

    def with_spread(
        self, final: Refinement, spread: ModelSpread | None, extra_covariance: np.ndarray | None = None
    ) -> TiltEvidence:
        """The evidence with the tilt's and the frame's sigmas of ``final`` plus ``spread`` (what is reported).

        ``extra_covariance`` (C, C) is added to the intrinsics' too (the widening of
        :mod:`tiltcal.solve.view_noise`), so that the sentence's sigma is the calibration's.
        """
        extra = 0.0 if spread is None else spread.intrinsic
        extra = extra + (0.0 if extra_covariance is None else extra_covariance)
        tilt, tilt_sigma = _tilt_deg(final, extra) if final.model.has("tilt") else (0.0, 0.0)
        frame = frame_sigma_deg(final) if spread is None else spread.frame_sigma_deg(final)
        return replace(self, tilt_deg=tilt, tilt_sigma_deg=tilt_sigma, frame_sigma_deg=frame)

    def test(self, name: str) -> NestedTest:
        return next(t for t in self.tests if t.name == name)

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

    def _sentence(self, consequence: bool) -> str:
        beyond_t, beyond_d = self.test("tilt beyond decentering"), self.test("decentering beyond tilt")
        only_t, only_d = self.test("tilt against neither"), self.test("decentering against neither")
        tilt = f"{self.tilt_deg:.2f} +- {_sig(self.tilt_sigma_deg)} deg"
        if self.verdict == "tilt":
            return (f"the data show a sensor tilt of {tilt}; decentering is ruled out (it adds nothing beyond the "
                    f"tilt: p = {beyond_d.p_value:.2g})")
        if self.verdict == "decentering":
            return (f"the data show decentering, not a sensor tilt (a tilt adds nothing beyond it: p = "
                    f"{beyond_t.p_value:.2g})" + ("; the tilt is fixed at 0" if consequence else ""))
        if self.verdict == "both":
            return (f"the data show a sensor tilt of {tilt} and decentering, each beyond the other (p = "
                    f"{beyond_t.p_value:.2g} and {beyond_d.p_value:.2g})")
        if self.verdict == "neither":
            return (f"the data show neither a sensor tilt (p = {only_t.p_value:.2g}) nor decentering (p = "
                    f"{only_d.p_value:.2g})" + ("; both are fixed at 0" if consequence else ""))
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
        }


def _sig(sigma_deg: float) -> str:
    """A tilt's sigma with two decimals, or two significant digits when smaller (never "+- 0.00")."""
    return f"{sigma_deg:.2f}" if sigma_deg >= 0.01 or sigma_deg == 0 else f"{sigma_deg:.2g}"


def f_test(
    name: str, null: Refinement, alt: Refinement, noise_variance: float, dof: int, held_out=None
) -> NestedTest:
    """``F = ((RSS_null - RSS_alt) / 2) / s^2`` and its exact ``F(2, dof)`` tail probability.

    ``held_out`` ``(null's, alternative's)`` held-out sums of squares per view (V,), optional: the gain
    and its standard error over views (module docstring); infinite or fewer than ``MIN_CV_VIEWS``, none.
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
    p = float((1.0 + q * f / dof) ** (-dof / 2.0))
    return NestedTest(name, null.model.name, alt.model.name, f, (q, dof), p, gain, se)


def noise_variance(ref: Refinement) -> tuple[float, int]:
    """``(s^2, d)``: a fit's residual variance over its ``d = n - p`` degrees of freedom (``n`` residual
    components), at least ``NOISE_FLOOR_PX^2``: on noise-free data rounding is no evidence."""
    dof = max(2 * len(ref.residuals_px) - int(np.sum(ref.free)), 1)
    return max(float(np.sum(ref.residuals_px**2)) / dof, NOISE_FLOOR_PX**2), dof


def tilt_evidence(fits: dict[str, Refinement], held_out: dict[str, np.ndarray] | None = None) -> TiltEvidence:
    """The evidence from the four fits (keys of :func:`evidence_models`), each on the same points.

    ``held_out``: each fit's held-out sums of squares per view, by the same keys (optional).
    """
    s2, dof = noise_variance(fits["both"])
    pairs = (
        ("tilt beyond decentering", "decentering", "both"),
        ("decentering beyond tilt", "tilt", "both"),
        ("tilt against neither", "neither", "tilt"),
        ("decentering against neither", "neither", "decentering"),
    )
    tests = tuple(
        f_test(name, fits[a], fits[b], s2, dof, None if held_out is None else (held_out[a], held_out[b]))
        for name, a, b in pairs
    )
    t, d = tests[0].significant, tests[1].significant
    if t and d:
        verdict = "both"
    elif t or d:
        verdict = "tilt" if t else "decentering"
    else:
        verdict = "indistinguishable" if tests[2].significant or tests[3].significant else "neither"
    used = fits["both" if verdict == "indistinguishable" else verdict]
    tilt, tilt_sigma = _tilt_deg(used)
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
    )


def _tilt_deg(ref: Refinement, extra_covariance: np.ndarray | None = None) -> tuple[float, float]:
    """The tilt angle ``acos(r33)`` of a fit and its one-sigma (delta method), degrees; 0, 0 without a tilt.

    ``extra_covariance`` (C, C) is added to the fit's (a :class:`ModelSpread`).
    """
    if not ref.model.has("tilt"):
        return 0.0, 0.0
    rho, sigma = ref.intrinsics.rho, ref.intrinsics.sigma
    angle = float(np.arccos(np.clip(np.cos(rho) * np.cos(sigma), -1.0, 1.0)))
    idx = list(ref.model.tilt_idxs)
    full = ref.intrinsic_covariance if extra_covariance is None else ref.intrinsic_covariance + extra_covariance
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


def frame_sigma_deg(ref: Refinement, extra_variance: np.ndarray | None = None) -> float:
    """Median over views of the largest one-sigma of the camera frame's orientation (rotation angle), degrees.

    ``extra_variance`` (V, 3) is added to the variances of each view's Rodrigues vector (a :class:`ModelSpread`).
    """
    rvec = np.array([p.rvec for p in ref.poses])
    cov = ref.parameter_covariance.pose()[:, :3, :3]
    if extra_variance is not None:
        cov = cov + extra_variance[:, :, None] * np.eye(3)
    jl = left_jacobian(rvec)  # a change of rvec turns the frame by J_l drvec
    if not np.all(np.isfinite(cov)):
        return float("inf")
    top = np.sqrt(np.maximum(np.linalg.eigvalsh(jl @ cov @ jl.transpose(0, 2, 1))[:, -1], 0.0))
    return float(np.degrees(np.median(top)))


@dataclass(frozen=True)
class ModelSpread:
    """The uncertainty between the explanations of the evidence, added to the final fit's own.

    With ``d_m`` the difference between fit ``m`` and the final fit, parameter by parameter (0 for a
    parameter ``m`` lacks), and ``w_m`` its Akaike weight, ``B = sum_m w_m d_m d_m^T``: the between-model
    term of model averaging (module docstring). ``intrinsic`` (C, C) in the final model's order,
    ``pose_variance`` (V, 6) the diagonal of each pose's block.
    """

    intrinsic: np.ndarray
    pose_variance: np.ndarray
    explanations: tuple = ()  # ((Intrinsics, poses), ...): the fits, for a spread of other quantities
    weights: tuple[float, ...] = ()

    @classmethod
    def between(cls, final: Refinement, explanations, weights) -> ModelSpread:
        """From the fits ``explanations`` and their weights ``weights`` (same order)."""
        names = final.model.parameter_names
        x = final.intrinsics.vector(names)
        p = np.array([q.vector() for q in final.poses])
        w = np.asarray(weights, float)
        d_c = np.array([e.intrinsics.vector(names) - x for e in explanations])
        d_p = np.array([[q.vector() for q in e.poses] for e in explanations]) - p
        return cls(
            (d_c * w[:, None]).T @ d_c,
            np.einsum("m,mvk->vk", w, d_p**2),
            tuple((e.intrinsics, e.poses) for e in explanations),
            tuple(float(x) for x in w),
        )

    def spread_of(self, value_of) -> np.ndarray:
        """``sum_m w_m d_m d_m^T`` of any quantity: ``value_of(intrinsics, poses)`` (..., K) of each explanation,
        ``d_m`` its difference from the final fit's (``value_of`` returns that difference). (..., K, K)."""
        d = [np.asarray(value_of(i, p), float) for i, p in self.explanations]
        return sum(w * np.einsum("...k,...l->...kl", x, x) for w, x in zip(self.weights, d))

    def frame_sigma_deg(self, final: Refinement) -> float:
        """:func:`frame_sigma_deg` of ``final`` with this spread added to its rotations' variances."""
        return frame_sigma_deg(final, self.pose_variance[:, :3])
