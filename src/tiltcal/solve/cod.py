"""Centre-of-distortion search (paper Sec. V-C; docs/model.md section 4).

Two estimators, both searched by a shrinking grid that is vectorised over candidates:

``"residual"`` (default)
    Minimise the algebraic residual of the (g)RAC linear system itself over the centre: the
    smallest eigenvalue of ``A(c)^T A(c)`` summed over views (Lenz & Tsai's criterion; the gRAC
    system of Eq. 7 has the same columns as Tsai's RAC system, so it is also the RAC centre).
    ``A(c)^T A(c)`` is a quadratic form of one 12 x 12 Gram matrix per view, so a candidate costs
    an 8 x 8 eigenvalue problem, not a pass over the points.
``"paper"``
    The paper's iteration as written: for every candidate, solve gRAC, map the pixels to the
    frontal plane with the recovered tilt (Eq. 4), find the RAC centre of those frontal points
    (Lenz-Tsai, by the same residual), map it back to pixels and score
    ``E = |u0 - u0*| + |v0 - v0*|``; keep the best candidate, shrink the grid around it and stop
    when ``E`` or the grid step is below a threshold.

``benchmarks/bench_cod.py`` compares both; the residual criterion is the default because it
measured more accurate and faster (docs/benchmarks.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.model.camera import frontal_to_sensor
from tiltcal.solve.grac import (
    closed_form_batch,
    design_features,
    normal_matrices,
    normalise_world,
    null_vectors,
    tilt_matrices,
)
from tiltcal.solve.views import view_rows

__all__ = ["CodResult", "search_cod", "score_grid", "paper_score", "COD_METHODS", "MAX_SEARCH_VIEWS"]

COD_METHODS = ("residual", "paper")
MAX_SEARCH_VIEWS = 64  # views the centre search uses at most (search_cod)


@dataclass(frozen=True)
class CodResult:
    cod_px: tuple[float, float]
    score: float
    rounds: int
    path_px: np.ndarray  # best candidate of every round, (rounds, 2)


def _grid(centre: np.ndarray, half: np.ndarray, n: int) -> np.ndarray:
    """Candidates ``(..., n*n, 2)`` on an ``n x n`` grid of half-width ``half`` about ``centre``."""
    t = np.linspace(-1.0, 1.0, n)
    gx, gy = np.meshgrid(t, t)
    offs = np.column_stack([gx.ravel(), gy.ravel()])
    return centre[..., None, :] + offs * half[..., None, :]


def _residual_minimum(
    grams: np.ndarray, centre: np.ndarray, half: np.ndarray, rounds: int, n: int = 5, n_first: int = 9
):
    """Minimise ``sum_v lambda_min(M(c)^T G_bv M(c))`` over ``c`` for every batch item ``b``.

    A shrinking grid: ``n_first x n_first`` candidates, then ``n x n`` at half the width each round.

    ``grams`` (B, V, 12, 12); ``centre``, ``half`` (B, 2) in the units of the features.
    Returns the centre (B, 2), the residual (B,) and the path (rounds, B, 2).
    """
    bsz, nv = grams.shape[:2]
    centre = np.array(centre, float)
    half = np.array(half, float)
    path = []
    best = np.zeros(bsz)
    for it in range(rounds):
        cand = _grid(centre, half, n_first if it == 0 else n)  # (B, K, 2)
        k = cand.shape[1]
        c_flat = np.broadcast_to(cand[:, None], (bsz, nv, k, 2)).reshape(-1, 2)
        g_flat = np.broadcast_to(grams[:, :, None], (bsz, nv, k, 12, 12)).reshape(-1, 12, 12)
        normal = normal_matrices(g_flat, c_flat)
        ev = np.linalg.eigvalsh(normal)[:, 0].reshape(bsz, nv, k).sum(axis=1)
        i = np.argmin(ev, axis=1)
        centre = cand[np.arange(bsz), i]
        best = ev[np.arange(bsz), i]
        path.append(centre.copy())
        half = half / 2.0
    return centre, best, np.array(path)


def _view_data(points_w, pixels, view, pixel_size_mm, max_views: int | None = None):
    """Each view's normalised world points and sensor coordinates (mm), at most ``max_views`` views.

    With more views than that, ``max_views`` of them evenly spaced in index order are kept.
    """
    rows = view_rows(view, int(view.max()) + 1)
    if max_views is not None and len(rows) > max_views:
        rows = [rows[i] for i in np.linspace(0, len(rows) - 1, max_views).astype(int)]
    out = []
    for m in rows:
        frame = normalise_world(points_w[m])
        out.append((frame.apply(points_w[m]), pixels[m] * np.asarray(pixel_size_mm)))
    return out


def search_cod(
    points_w: np.ndarray, pixels: np.ndarray, view: np.ndarray, pixel_size_mm, image_size, method: str = "residual",
    start_px: tuple[float, float] | None = None, span: float = 0.25, tol_px: float = 0.05, max_rounds: int = 30,
) -> CodResult:
    """Search the centre of distortion.

    Parameters
    ----------
    start_px : the first grid's centre (default: the image centre).
    span : half-width of the first grid as a fraction of the image size.
    tol_px : stop when the grid step (and, for ``"paper"``, the score ``E``) is below this.

    With more than ``MAX_SEARCH_VIEWS`` (64) views, 64 evenly spaced ones are searched on: the centre is
    one parameter of every view, 64 views determine it far better than the closed form needs (the
    refinement, on every view, then estimates it), and the search costs in proportion to the views.
    """
    if method not in COD_METHODS:
        raise ValueError(f"unknown centre-of-distortion method {method!r}; choose from {COD_METHODS}")
    pw = np.asarray(points_w, float)
    pix = np.asarray(pixels, float)
    sxy = np.asarray(pixel_size_mm, float)
    w, h = image_size
    start = np.array(start_px if start_px is not None else ((w - 1) / 2.0, (h - 1) / 2.0), float)
    half_px = span * np.array([w, h], float)
    rounds = max(1, min(max_rounds, int(np.ceil(np.log2(half_px.max() / 3.0 / tol_px)))))
    views = _view_data(pw, pix, np.asarray(view), pixel_size_mm, MAX_SEARCH_VIEWS)
    if method == "residual":
        grams = np.stack([(f.T @ f) for f in (design_features(s, p) for p, s in views)])[None]
        c, score, path = _residual_minimum(grams, (start * sxy)[None], (half_px * sxy)[None], rounds)
        return CodResult(tuple(float(t) for t in c[0] / sxy), float(score[0]), rounds, path[:, 0] / sxy)
    return _search_paper(views, sxy, start, half_px, tol_px, rounds)


def score_grid(points_w, pixels, view, pixel_size_mm, cand_px: np.ndarray, method: str = "residual") -> np.ndarray:
    """The search criterion at candidate centres ``cand_px`` (K, 2): what :func:`search_cod` minimises.

    ``"residual"``: the summed smallest eigenvalues (mm^2, scale of the normalised system);
    ``"paper"``: the paper's ``E`` in pixels.
    """
    sxy = np.asarray(pixel_size_mm, float)
    views = _view_data(np.asarray(points_w, float), np.asarray(pixels, float), np.asarray(view), pixel_size_mm)
    cand = np.asarray(cand_px, float)
    if method == "paper":
        return paper_score(views, sxy, cand)
    grams = np.stack([(f.T @ f) for f in (design_features(s, p) for p, s in views)])
    c_mm = np.broadcast_to((cand * sxy)[None], (len(views), len(cand), 2)).reshape(-1, 2)
    g = np.broadcast_to(grams[:, None], (len(views), len(cand), 12, 12)).reshape(-1, 12, 12)
    return np.linalg.eigvalsh(normal_matrices(g, c_mm))[:, 0].reshape(len(views), len(cand)).sum(axis=0)


def paper_score(views, sxy: np.ndarray, cand_px: np.ndarray) -> np.ndarray:
    """The paper's ``E`` for candidate centres ``cand_px`` (K, 2), averaged over views."""
    k = len(cand_px)
    score = np.zeros(k)
    for pn, sensor in views:
        s = sensor[None] - (cand_px * sxy)[:, None]  # (K, N, 2)
        feats = design_features(s, pn)
        a8 = feats[..., :8]
        normal = np.swapaxes(a8, 1, 2) @ a8
        _, hvec = null_vectors(normal)
        batch = closed_form_batch(hvec, s, pn, tilted=True)
        best = batch.best()
        ar = np.arange(k)
        lam = batch.focal_length_mm[ar, best]
        r = tilt_matrices(batch.rho[ar, best], batch.sigma[ar, best])
        ok = np.isfinite(lam) & batch.valid[ar, best]
        lam = np.where(ok, lam, 1.0)
        abc = np.einsum("kni,kij->knj", s, r[:, :2, :])
        pf = lam[:, None, None] * abc[..., :2] / (abc[..., 2:3] + lam[:, None, None])
        ff = design_features(pf, pn)
        gf = np.swapaxes(ff, 1, 2) @ ff
        half = np.abs(pf).max(axis=1) * 0.25
        c, _, _ = _residual_minimum(gf[:, None], np.zeros((k, 2)), half, rounds=18, n=5, n_first=5)
        # the frontal centre back on the sensor (no distortion in this map), then to pixels
        e = np.abs(frontal_to_sensor(c, r, lam) / sxy).sum(axis=1)
        score += np.where(ok, e, np.inf)
    return score / len(views)


def _search_paper(views, sxy, start, half_px, tol_px, rounds):
    centre = start.copy()
    half = half_px.copy()
    path = []
    e_best = np.inf
    it = 0
    for it in range(1, rounds + 1):  # noqa: B007 (the count is returned)
        cand = _grid(centre, half, 7)
        e = paper_score(views, sxy, cand)
        i = int(np.argmin(e))
        centre, e_best = cand[i], float(e[i])
        path.append(centre.copy())
        if e_best < tol_px and half.max() / 3.0 < 1.0:
            break
        half = half / 2.0
    return CodResult((float(centre[0]), float(centre[1])), e_best, it, np.array(path))
