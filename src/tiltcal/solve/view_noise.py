"""The noise of each view, and sigmas that hold when corner errors differ and correlate (docs/model.md section 9).

Corners detected in images do not have the one independent Gaussian noise that the least-squares
covariance ``s^2 S^-1`` assumes:

- **each image has its own noise** (its blur, its contrast, its distance): :func:`view_variances`
  estimates it from the view's residuals and Bartlett's test (:func:`bartlett_p`) says whether the
  views differ more than chance allows;
- **errors within an image are correlated** (a detector displaces neighbouring corners alike; a lens
  model slightly wrong bends a whole view).

Both make ``s^2 S^-1`` too small. :func:`cluster_ratios` compares it with the cluster-robust
(sandwich) covariance over views, ``S^-1 (sum_v b_v b_v^T) S^-1`` with ``b_v`` view ``v``'s share of
the reduced gradient, which holds whatever the noise of each view and its correlation within the view;
:func:`inflation` takes the larger of the two variances for each intrinsic.

The fit itself is not reweighted by view: on real data the views' residuals differ mostly by what the
model misses, not by noise, and weighting then moved Zhang's published focal length by 2.4 of its
sigmas. The estimate stays the plain least-squares one (OpenCV's and the literature's); its sigmas are
made to hold.

The sandwich's expectation under independent noise is not ``s^2 S^-1``: at the optimum the views'
gradients sum to zero, so ``E[sum_v b_v b_v^T] = s^2 (S - sum_v A_v S^-1 A_v)`` (``A_v`` the view's
share of ``S``), and the ratio is taken against that expectation. It has about ``V - 1`` degrees of
freedom (``V`` views): with fewer than ``MIN_CLUSTER_VIEWS`` views it is not used. A bias common to
every view (the same detector error in each image) moves the estimate without any scatter between
views: no resampling of the views can see it, only a detector without it.

**Each view's pose.** A pose is one view's alone, so no scatter between views measures its sigma, and an error
field smooth over an image moves it as a whole: the field's components that look like a turn or a shift of the
view are taken up by its pose, invisible in its residuals. :func:`smooth_field` models a view's errors as white
noise ``s^2`` plus a field ``B a`` (``B`` the polynomials of the normalised image coordinates up to degree 2 on
each axis, 12 columns; ``a`` with variance ``t^2`` a coefficient, drawn anew for each image) and estimates
``s^2`` and ``t^2`` from the residuals' parts inside and outside the span of ``B`` (method of moments, pooled over
the views). Beyond chance (``CORRELATED_P``), each pose's covariance given the intrinsics gains
``t^2 (M B)(M B)^T``, ``M = (J^T J)^-1 J^T`` the view's pose estimator: the part of the field its pose took
up. On the smooth fields of ``benchmarks/bench_coverage.py`` (1-3 times the noise, planar) the views' orientations
were 2.2-5.8 times their sigma on their worst axis (``auto`` on a plain, tilted or decentered lens, and ``k2+tilt``),
0.93-1.20 with it; with white noise and video stills nothing changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltcal.base.errors import shorten
from tiltcal.solve.model_selection import group_sums
from tiltcal.solve.refine import Refinement, ReprojectionProblem

__all__ = [
    "HETEROGENEITY_P",
    "MIN_CLUSTER_VIEWS",
    "CORRELATED_P",
    "REFUSE_P",
    "significant",
    "ViewNoise",
    "view_variances",
    "bartlett_p",
    "cluster_ratios",
    "same_pose_groups",
    "shared_errors",
    "sandwich",
    "inflation",
    "widened",
    "view_noise",
    "SmoothField",
    "field_basis",
    "smooth_field",
]

HETEROGENEITY_P = 1e-3  # Bartlett's p below this: the views' noises differ (reported)
MIN_CLUSTER_VIEWS = 5  # fewer views: the cluster-robust variance is too noisy to use unless significant
CORRELATED_P = 1e-3  # a cluster ratio whose chi-square(V - 1) tail is below this is beyond chance
REFUSE_P = 1e-6  # with 3 views or fewer a ratio this far beyond chance refuses (1e-3 refused clean data:
# chi-square(2) has a long tail, and a test runs for every intrinsic)
SAME_POSE_CHI2 = 38.25833637720969  # chi-square(6)'s 1 - 1e-6 quantile: poses closer (6-D, in sigmas) are one
WARN_P = 0.05  # with fewer than MIN_CLUSTER_VIEWS views, a ratio beyond this and not widened is warned of


@dataclass(frozen=True)
class ViewNoise:
    """The noise model behind a calibration's sigmas.

    Attributes
    ----------
    sigma_px : (V,) array
        Each view's noise, px per coordinate, from its residuals (degrees of freedom corrected).
    heterogeneity_p : float
        Bartlett's p-value of "every view has the same noise" (below ``HETEROGENEITY_P``: they differ).
    cluster_ratio : (C,) array
        Cluster-robust over model variance of each of the model's intrinsics, over ``shared`` (1 in expectation
        with independent errors; NaN for a fixed parameter).
    inflation : (C,) array
        The factor applied to each variance (:func:`inflation`).
    groups : (V,) int array
        The pose of each view (:func:`same_pose_groups`): views of one pose count as one in the ratios.
    shared : float
        :func:`shared_errors`: every variance is widened by this factor, then by :func:`inflation` of the
        ratios beyond it.
    field : SmoothField or None
        :func:`smooth_field`, the part of each view's errors its pose takes up (the calibration's final fit).
    """

    sigma_px: np.ndarray
    heterogeneity_p: float
    cluster_ratio: np.ndarray
    inflation: np.ndarray
    groups: np.ndarray | None = None
    shared: float = 1.0  # the design effect of views of one pose (shared_errors)
    field: SmoothField | None = None  # each view's smooth error field, which its pose takes up (smooth_field)

    @property
    def pose_extra(self) -> np.ndarray | None:
        """What each pose's covariance given the intrinsics gains for the smooth field (V, 6, 6), or None."""
        return None if self.field is None else self.field.pose_extra

    @property
    def n_groups(self) -> int:
        """The distinct poses: the independent views the cluster-robust check counts."""
        return len(self.sigma_px) if self.groups is None else int(np.max(self.groups)) + 1

    @property
    def undetermined(self) -> bool:
        """The errors are correlated within views beyond chance and 3 poses or fewer cannot say how much."""
        return bool(self.n_groups <= 3 and significant(self.cluster_ratio, self.n_groups, REFUSE_P).any())

    def warnings(self, names: tuple[str, ...], view_ids=None) -> list[dict]:
        """A ``same-pose`` warning naming views that hold one pose, and a ``correlated-errors`` one when, with
        fewer than ``MIN_CLUSTER_VIEWS`` poses, a ratio is beyond chance at 5 % but not widened (with so few
        views the check is too weak to set the sigmas by)."""
        out = self._same_pose_warning(view_ids)
        n_views = self.n_groups
        if n_views >= MIN_CLUSTER_VIEWS:
            return out
        # one test over the intrinsics (Bonferroni): 5 % for each of 7 warned a fifth of clean fits
        doubt = significant(self.cluster_ratio, n_views, WARN_P / len(names)) & (self.inflation == 1.0)
        if not doubt.any():
            return out
        worst = int(np.nanargmax(np.where(doubt, self.cluster_ratio, np.nan)))
        message = (
            f"the corner errors may be correlated within views ({names[worst]}'s scatter between views is "
            f"{self.cluster_ratio[worst]:.3g} times what independent errors give; p < {WARN_P / len(names):.2g}): with "
            f"{n_views} views the sigmas cannot be widened for it and may be too small; give 5 views or more"
        )
        return out + [{"code": "correlated-errors", "message": message, "parameters": []}]  # not unidentifiable

    def _same_pose_warning(self, view_ids) -> list[dict]:
        if self.groups is None or self.n_groups == len(self.groups):
            return []
        ids = [str(v) for v in (view_ids if view_ids is not None else range(len(self.groups)))]
        sizes = np.bincount(self.groups)
        first = int(np.argmax(sizes > 1))
        members = [shorten(ids[v]) for v in np.flatnonzero(self.groups == first)]
        example = ", ".join(members[:4]) + (", ..." if len(members) > 4 else "")
        message = (
            f"{len(self.groups)} views hold {self.n_groups} distinct poses (views {example} are one pose within "
            "their noise, as video stills are): their errors are taken as shared, each pose counting as one "
            "view in the sigmas and the tilt evidence"
        )
        return [{"code": "same-pose", "message": message, "parameters": []}]

    def widen(self, covariance: np.ndarray) -> np.ndarray:
        """A (C, C) covariance of the model's intrinsics with each variance multiplied by its ``inflation``."""
        return widened(covariance, self.inflation)

    def record(self, names: tuple[str, ...]) -> dict:
        """The JSON record: per-view sigmas, the test, and per-intrinsic ratio and inflation by name."""
        return {
            "view_sigma_px": [float(s) for s in self.sigma_px],
            "heterogeneity_p": float(self.heterogeneity_p),
            "views_differ": bool(self.heterogeneity_p < HETEROGENEITY_P),
            "cluster_ratio": {n: _finite(r) for n, r in zip(names, self.cluster_ratio)},
            "inflation": {n: float(f) for n, f in zip(names, self.inflation)},
            "distinct_poses": self.n_groups,
            "shared_errors": float(self.shared),
            "pose_group": None if self.groups is None else [int(g) for g in self.groups],
            "smooth_field": None if self.field is None else self.field.record(),
        }


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def view_variances(
    residuals_px: np.ndarray, view: np.ndarray, n_views: int, n_free: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each view's noise variance, px^2 per coordinate, and its degrees of freedom, ``(V,)`` each.

    ``RSS_v / d_v`` with ``d_v = 2 n_v - 6 - (n_free - 6 V) n_v / N``: the view's residual count less its
    pose and its share of the other free parameters (``n_free`` of them in all).
    """
    view = np.asarray(view)
    n_v = np.bincount(view, minlength=n_views).astype(float)
    rss = np.bincount(view, np.sum(np.asarray(residuals_px, float) ** 2, axis=1), minlength=n_views)
    shared = max(n_free - 6 * n_views, 0)
    dof = 2.0 * n_v - 6.0 - shared * n_v / max(n_v.sum(), 1.0)
    return rss / np.maximum(dof, 1.0), np.maximum(dof, 1.0)


def bartlett_p(variances: np.ndarray, dof: np.ndarray) -> float:
    """Bartlett's test of equal variances: the p-value of the statistic against chi-square(k - 1)."""
    var, d = np.asarray(variances, float), np.asarray(dof, float)
    ok = (d > 0) & (var > 0) & np.isfinite(var)
    var, d = var[ok], d[ok]
    k = len(var)
    if k < 2:
        return 1.0
    pooled = np.sum(d * var) / np.sum(d)
    stat = np.sum(d) * math.log(pooled) - np.sum(d * np.log(var))
    stat /= 1.0 + (np.sum(1.0 / d) - 1.0 / np.sum(d)) / (3.0 * (k - 1))
    return float(chi2_tail(k - 1, stat))


def chi2_tail(dof: int, x) -> np.ndarray:
    """``P(chi-square(dof) > x)`` for an integer ``dof >= 1`` (Abramowitz & Stegun 26.4.4 and 26.4.5), ``x`` any shape.

    Even ``dof``: ``exp(-x/2) sum_{i < dof/2} (x/2)^i / i!``; odd: ``erfc(sqrt(x/2))`` plus
    ``exp(-x/2) sum_{i=1}^{(dof-1)/2} (x/2)^(i-1/2) / Gamma(i + 1/2)``; each term summed from its logarithm, so
    that neither a large ``dof`` nor a large ``x`` over- or underflows; 0 at ``x = inf``. Here rather than
    scipy.special's: that import costs 0.3-0.5 s, more than a calibration. Against it: within 1e-13 relative up to
    ``dof = 100``, 1e-11 at 1,000 and 1e-9 at 100,000 (the sum of ``dof / 2`` terms); the tests check 1e-10 to 2,000.
    """
    if int(dof) != dof or dof < 1:
        raise ValueError(f"dof must be a positive integer, not {dof}")
    dof = int(dof)
    x = np.maximum(np.asarray(x, float), 0.0)
    half = x / 2.0
    with np.errstate(divide="ignore"):
        log_half = np.log(half)[..., None]
    if dof % 2 == 0:
        i = np.arange(dof // 2, dtype=float)
        log_gamma = np.concatenate([[0.0], np.cumsum(np.log(i[1:]))])  # log i!
        base = np.zeros(x.shape)
    else:
        i = np.arange(1, (dof - 1) // 2 + 1, dtype=float) - 0.5
        log_gamma = 0.5 * np.log(np.pi) + np.cumsum(np.log(i))  # log Gamma(i + 1/2), i = 1/2, 3/2, ...
        base = np.vectorize(math.erfc, otypes=[float])(np.sqrt(half))
    if not len(i):
        return base
    with np.errstate(invalid="ignore"):
        log_terms = -half[..., None] + np.where(i > 0, i * log_half, 0.0) - log_gamma
    return np.where(np.isinf(x), 0.0, base + np.sum(np.exp(np.nan_to_num(log_terms, nan=-np.inf)), axis=-1))


def same_pose_groups(ref: Refinement) -> np.ndarray:
    """The group (V,) of each view, numbered in order of first appearance: views whose poses agree within their noise.

    Two views are one pose when every pose coordinate agrees within their noise: ``sum_k (p_uk - p_vk)^2 /
    (2 min(s_uk^2, s_vk^2))`` below ``SAME_POSE_CHI2`` (chi-square with 6 degrees of freedom at ``1 - 1e-6``);
    groups are the connected sets. The smaller sigma of each coordinate, not their sum: a view of garbage
    has huge sigmas and would otherwise join every view into one group. Video stills of one pose (the board
    did not move between frames) share their detector errors, and counted as independent views they make
    every sigma too small by the square root of the frames per pose. Distinct placements of a board differ
    by thousands of sigmas. Views grouped that do have independent errors only cost the cluster-robust check
    its degrees of freedom.
    """
    p = np.array([q.vector() for q in ref.poses])
    var = ref.pose_sigma**2
    n = len(p)
    if n < 2 or not np.all(np.isfinite(var)):
        return np.arange(n)
    rows, cols = [], []
    for start in range(0, n, 256):  # the pairs in blocks of rows: (256, V, 6) at a time
        pair_var = 2.0 * np.minimum(var[start : start + 256, None], var[None])  # the more precise view's noise
        d2 = np.sum((p[start : start + 256, None] - p[None]) ** 2 / pair_var, axis=-1)
        r, c = np.nonzero(d2 < SAME_POSE_CHI2)
        rows.append(r + start)
        cols.append(c)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    pairs = rows != cols
    if not pairs.any():  # every view its own pose (the usual capture): no graph needed
        return np.arange(n)
    from scipy.sparse import coo_matrix  # deferred: start-up time
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(int(pairs.sum())), (rows[pairs], cols[pairs])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    _, first, inverse = np.unique(label, return_index=True, return_inverse=True)
    return np.argsort(np.argsort(first))[inverse]  # numbered by first view


def sandwich(ref: Refinement, groups: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(idx, robust, expected)``: the cluster-robust covariance of the free intrinsics ``idx`` and its expectation.

    ``robust = S^-1 (sum_g b_g b_g^T) S^-1`` over the groups of views ``groups`` (default each view its own),
    ``b_g`` the group's share of the reduced gradient; ``expected = S^-1 (S - sum_g A_g S^-1 A_g) S^-1`` is
    its expectation over ``s^2`` under independent errors (module docstring). Library units, (c, c) each.
    """
    eq = ref.normal_equations
    c = eq.n_intrinsics
    idx, a, b, s = eq.view_shares(ref.free[:c])
    if groups is not None:
        a, b = group_sums(a, groups), group_sums(b, groups)
    d = np.sqrt(np.where(np.diag(s) > 0, np.diag(s), 1.0))  # to unit curvature: the intrinsics' units differ by 1e10
    s, a, b = s / np.outer(d, d), a / np.outer(d, d), b / d
    s_inv = np.linalg.pinv(s, hermitian=True)
    robust = s_inv @ (b.T @ b) @ s_inv
    expected = s_inv @ (s - np.einsum("vij,jk,vkl->il", a, s_inv, a)) @ s_inv
    return idx, robust / np.outer(d, d), expected / np.outer(d, d)


def cluster_ratios(ref: Refinement, groups: np.ndarray | None = None) -> np.ndarray:
    """Cluster-robust over model variance of each intrinsic (C,), NaN for a fixed one (module docstring).

    Over the groups of views ``groups`` (:func:`same_pose_groups`; default each view its own).
    """
    c = ref.normal_equations.n_intrinsics
    out = np.full(c, np.nan)
    n_groups = ref.normal_equations.n_views if groups is None else int(np.max(groups)) + 1
    if n_groups < 2:
        return out
    idx, robust, expected = sandwich(ref, groups)
    s2 = ref.parameter_covariance.noise_variance  # the refinement's own, that of its covariance
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.diag(robust) / (s2 * np.diag(expected))
    out[idx] = np.where(np.diag(expected) > 0, ratio, np.nan)
    return out


def significant(ratios: np.ndarray, n_views: int, p: float = CORRELATED_P) -> np.ndarray:
    """Which cluster ratios (C,) exceed 1 beyond chance: ``ratio (V - 1)`` beyond chi-square(V - 1)'s ``1 - p``."""
    dof = max(n_views - 1, 1)
    r = np.asarray(ratios, float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r > 1.0) & (chi2_tail(dof, np.where(np.isfinite(r), r, 0.0) * dof) < p)


def inflation(ratios: np.ndarray, n_views: int) -> np.ndarray:
    """The variance factor of each intrinsic (C,) from its cluster ratio (module docstring).

    With ``nu = V - 1`` degrees of freedom: ``max(1, ratio)`` with ``MIN_CLUSTER_VIEWS`` views or more;
    a ratio beyond chance (:func:`significant`) is itself a variance estimated with ``nu`` degrees of
    freedom, and error / sigma then has Student's spread, ``sqrt(nu / (nu - 2))``: its factor is
    ``ratio nu / (nu - 2)`` (4 views and more). With fewer views only a significant ratio counts (and
    :func:`tiltcal.solve.pipeline.calibrate` refuses the result when ``nu <= 2``: see :attr:`ViewNoise.undetermined`).

    On 40 simulated planar captures of 12 views it kept the RMS of error / sigma within 0.79-1.10 for every
    intrinsic with independent noise and with smooth errors per view of 2 to 5 times the noise (the
    model's own sigmas alone: up to 1.76).
    """
    ratios = np.asarray(ratios, float)
    nu = n_views - 1
    out = np.where(np.isfinite(ratios), np.maximum(ratios, 1.0), 1.0)
    if n_views < MIN_CLUSTER_VIEWS:
        out = np.ones_like(ratios)
    if nu > 2:
        strong = significant(ratios, n_views)
        out[strong] = ratios[strong] * nu / (nu - 2)
    return out


def widened(covariance: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """``covariance`` (K, K) with each variance multiplied by ``factor`` (K,) and each covariance by the factors'
    geometric mean (the correlations kept)."""
    root = np.sqrt(np.asarray(factor, float))
    return np.asarray(covariance, float) * np.outer(root, root)


def shared_errors(residuals_px: np.ndarray, view: np.ndarray, points_w: np.ndarray, groups: np.ndarray) -> float:
    """The design effect of views of one pose: how many times too small their shared errors make each variance.

    For each group of views of one pose (:func:`same_pose_groups`) the residuals of the target points seen in
    two or more of its views give the fraction ``rho`` of their variance the views share, ``1 - W / T`` (``W``
    the variance about each point's mean over the views, ``T`` the residuals' mean square); the group's effect
    is ``1 + (n_g - 1) rho`` (Kish's design effect) and the capture's ``V / sum_g n_g / deff_g``: the group
    size for stills that share their detector errors exactly, 1 for stills with errors of their own. Unlike
    the cluster-robust ratio it needs no degrees of freedom between poses: it is exact with 2 poses.
    """
    groups = np.asarray(groups, int)
    sizes = np.bincount(groups)
    if sizes.max() < 2:
        return 1.0
    res = np.asarray(residuals_px, float)
    group_of = groups[np.asarray(view, int)]
    # one id per (group, target point): the same corner seen in the views of one pose
    _, point = np.unique(np.round(np.asarray(points_w, float), 6), axis=0, return_inverse=True)
    key = group_of * (int(point.max()) + 1) + point.ravel()
    ids, inverse, copies = np.unique(key, return_inverse=True, return_counts=True)
    mean = np.zeros((len(ids), 2))
    np.add.at(mean, inverse, res)
    mean /= copies[:, None]
    within = np.sum((res - mean[inverse]) ** 2, axis=1)
    seen = copies[inverse] > 1
    dof = (copies[inverse] - 1) / copies[inverse]  # each row's share of its point's c - 1 degrees of freedom
    g, n = group_of[seen], len(sizes)
    w = np.bincount(g, within[seen], n) / np.maximum(np.bincount(g, dof[seen], n), 1e-300)  # about each mean
    t = np.bincount(g, np.sum(res[seen] ** 2, axis=1), n) / np.maximum(np.bincount(g, minlength=n), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(t > 0, np.clip(1.0 - w / t, 0.0, 1.0), 0.0)
    effect = np.where(sizes > 1, 1.0 + (sizes - 1) * rho, 1.0)
    return float(len(groups) / np.sum(sizes / effect))


def view_noise(ref: Refinement, residuals_px: np.ndarray, view: np.ndarray, points_w: np.ndarray) -> ViewNoise:
    """The :class:`ViewNoise` of a refinement from the residuals ``(N, 2)`` of the points it fitted, their views and
    target points: :func:`shared_errors`' design effect times :func:`inflation` of the ratios beyond it."""
    n_views = ref.normal_equations.n_views
    var, dof = view_variances(residuals_px, view, n_views, int(np.sum(ref.free)))
    groups = same_pose_groups(ref)
    n_groups = int(np.max(groups)) + 1 if len(groups) else 0
    shared = shared_errors(residuals_px, view, points_w, groups)
    ratios = cluster_ratios(ref, groups) / shared  # beyond what the views of one pose share
    return ViewNoise(np.sqrt(var), bartlett_p(var, dof), ratios, shared * inflation(ratios, n_groups), groups, shared)


@dataclass(frozen=True)
class SmoothField:
    """Each view's errors as white noise plus a smooth field (module docstring, Each view's pose).

    Attributes
    ----------
    noise_px : float
        The white noise's sigma, px per coordinate (``s``).
    field_px : float
        The field's sigma per coefficient of :func:`field_basis` (``t``), px; 0 when not beyond chance.
    p_value : float
        The tail of "no field" (the residuals' part in the field's span against chi-square).
    pose_extra : (V, 6, 6) array
        What each pose's covariance given the intrinsics gains (rvec rad, tvec mm); zeros when ``field_px`` is 0.
    """

    noise_px: float
    field_px: float
    p_value: float
    pose_extra: np.ndarray

    def record(self) -> dict:
        return {"noise_px": float(self.noise_px), "field_px": float(self.field_px), "p_value": float(self.p_value)}


def field_basis(pixels: np.ndarray, image_size) -> np.ndarray:
    """``(N, 6)``: ``1, x, y, x y, x^2, y^2`` of each pixel, ``x, y`` its coordinates scaled to ``[-1, 1]`` over the
    image (``(W, H)``, px; None: over the pixels' extent). A field is ``B a`` on each axis, 12 coefficients."""
    pix = np.asarray(pixels, float)
    if image_size is None:
        lo, hi = pix.min(axis=0), pix.max(axis=0)
    else:
        lo, hi = np.zeros(2), np.asarray(image_size, float) - 1.0
    x = (2.0 * pix - (lo + hi)) / np.maximum(hi - lo, 1e-12)
    return np.column_stack([np.ones(len(x)), x[:, 0], x[:, 1], x[:, 0] * x[:, 1], x[:, 0] ** 2, x[:, 1] ** 2])


def smooth_field(ref: Refinement, points_w, pixels, view, image_size=None) -> SmoothField:
    """The :class:`SmoothField` of a converged fit ``ref`` of the points ``(points_w, pixels, view)``.

    Per view (sums over its points, no per-view loop): with ``P`` the projection on the span of its field ``B``
    (2n x 12) and ``H`` the hat matrix of its pose (its share of the intrinsics left out, as ``view_variances``
    leaves it), ``E[|P r|^2] = s^2 tr(P (I - H)) + t^2 |P (I - H) B|^2`` and ``E[|r|^2 - |P r|^2]`` likewise with
    ``I - P``; summed over the views, two equations in ``s^2, t^2``. "No field" is tested by ``|P r|^2 / s^2``,
    ``s^2`` from the part outside the span, against chi-square with ``sum tr(P (I - H))`` degrees of freedom.
    """
    problem = ReprojectionProblem.from_points(points_w, pixels, view, ref.intrinsics.pixel_size_mm, ref.model,
                                              ref.intrinsics)
    r, rows = problem.jacobian_rows(problem.pack(ref.intrinsics, ref.poses))
    c, n_views = problem.n_intrinsics, problem.n_views
    jp = rows[:, :, c:]  # (N, 2, 6): each point's two rows of its pose's Jacobian
    b = field_basis(problem.pixels, image_size)  # (N, 6), the same on both axes
    starts = problem.starts[:-1]
    gram_b = np.add.reduceat(b[:, :, None] * b[:, None, :], starts)  # (V, 6, 6); B^T B is its two copies
    bj = np.add.reduceat(b[:, None, :, None] * jp[:, :, None, :], starts).reshape(n_views, 12, 6)  # B^T J
    jj = np.add.reduceat(np.swapaxes(jp, 1, 2) @ jp, starts)  # J^T J
    br = np.add.reduceat(b[:, None, :] * r[:, :, None], starts).reshape(n_views, 12)  # B^T r
    rr = np.add.reduceat(np.sum(r**2, axis=1), starts)
    w, u = np.linalg.eigh(gram_b)  # one decomposition for the pseudo-inverse and the rank of B^T B
    keep = w > w[:, -1:] * 1e-12
    g_inv = (u * np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)[:, None, :]) @ np.swapaxes(u, 1, 2)
    zero = np.zeros_like(gram_b)
    bb, bb_inv = (np.block([[g, zero], [zero, g]]) for g in (gram_b, g_inv))  # (V, 12, 12)
    mb = np.linalg.solve(jj, np.swapaxes(bj, 1, 2))  # (V, 6, 12): (J^T J)^-1 J^T B
    bhb = bj @ mb  # B^T H B
    bd = bb - bhb  # B^T (I - H) B, symmetric
    q = np.einsum("vi,vi->v", br, (bb_inv @ br[:, :, None])[..., 0])  # |P r|^2
    tr_ph = np.sum(bb_inv * bhb, axis=(1, 2))  # tr(P H), both symmetric
    rank = 2.0 * keep.sum(axis=1)
    inside = np.sum((bd @ bb_inv) * bd, axis=(1, 2))  # |P (I - H) B|^2
    n = np.diff(problem.starts).astype(float)
    share = c * n / n.sum()  # the view's share of the intrinsics' degrees of freedom
    a1, a2 = rank - tr_ph, inside
    b1, b2 = 2.0 * n - 6.0 - share - a1, np.trace(bd, axis1=1, axis2=2) - inside
    ok = b1 > 0
    lhs = np.array([[a1[ok].sum(), a2[ok].sum()], [b1[ok].sum(), b2[ok].sum()]])
    rhs = np.array([q[ok].sum(), (rr - q)[ok].sum()])
    none = np.zeros((n_views, 6, 6))
    s2_out = rhs[1] / lhs[1, 0] if lhs[1, 0] > 0 else 0.0
    if not (s2_out > 0 and lhs[0, 0] >= 1 and abs(np.linalg.det(lhs)) > 0):
        return SmoothField(float(np.sqrt(max(s2_out, 0.0))), 0.0, 1.0, none)
    s2, t2 = np.linalg.solve(lhs, rhs)
    p = float(chi2_tail(max(int(round(lhs[0, 0])), 1), rhs[0] / s2_out))
    if not (t2 > 0 and p < CORRELATED_P):
        return SmoothField(float(np.sqrt(s2_out)), 0.0, p, none)
    return SmoothField(float(np.sqrt(max(s2, 0.0))), float(np.sqrt(t2)), p, t2 * mb @ np.swapaxes(mb, 1, 2))
