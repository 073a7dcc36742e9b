"""How far a pixel may move: the projection uncertainty over the image (as mrcal reports it).

For each pixel of a grid, the ray it sees (the calibration's back-projection) is projected back
with intrinsics drawn from their covariance (the intrinsic block of the refinement's covariance,
the poses marginalised): to first order the pixel's 2 x 2 covariance is ``J C J^T`` with ``J`` the
projection's Jacobian with respect to the intrinsics at that ray. The map is the one-sigma of its
major axis, in pixels. The ray is held fixed in the lens frame, so this is the conservative
version: mrcal's also re-aligns the camera frame, which can only reduce it.

The covariance is of the intrinsics ``names`` (any of ``LENS_PARAMETER_NAMES``, in that order: a lens
model's ``parameter_names`` and ``Refinement.intrinsic_covariance``); default the paper's seven.
"""

from __future__ import annotations

import numpy as np

from tiltcal.model.camera import pixels_to_normalized, project_lens_jacobian
from tiltcal.model.parameters import INTRINSIC_NAMES
from tiltcal.solve.robust import median

__all__ = ["projection_uncertainty", "projection_at"]


def _checked(covariance, names) -> np.ndarray:
    cov = np.asarray(covariance, float)
    if cov.shape != (len(names), len(names)):
        raise ValueError(f"a {cov.shape} covariance for the {len(names)} intrinsics {', '.join(names)}")
    return cov


def projection_uncertainty(
    intrinsics, covariance: np.ndarray, image_size, grid=(17, 13), names: tuple[str, ...] = INTRINSIC_NAMES
) -> dict:
    """``{u, v (grid axes, px), sigma_px (rows x cols), max_px, median_px, at_centre_px}``.

    ``covariance`` is (C, C) of the intrinsics ``names`` (module docstring).
    """
    names = tuple(names)
    covariance = _checked(covariance, names)
    w, h = image_size
    u = np.linspace(0, w - 1, grid[0])
    v = np.linspace(0, h - 1, grid[1])
    uu, vv = np.meshgrid(u, v)
    pix = np.column_stack([uu.ravel(), vv.ravel()])
    n = pixels_to_normalized(intrinsics, pix)
    ok = np.all(np.isfinite(n), axis=1)
    sig = np.full(len(pix), np.nan)
    _, d_int, _ = project_lens_jacobian(intrinsics, np.column_stack([n[ok], np.ones(ok.sum())]), names=names)
    cov = np.einsum("nik,kl,njl->nij", d_int, covariance, d_int)
    sig[ok] = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
    grid_sig = sig.reshape(uu.shape)
    centre = projection_at(intrinsics, covariance, [((w - 1) / 2, (h - 1) / 2)], names=names)[0]
    return {
        "u": u.tolist(),
        "v": v.tolist(),
        "sigma_px": [[None if not np.isfinite(x) else float(x) for x in row] for row in grid_sig],
        "max_px": float(np.nanmax(sig)),
        "median_px": float(median(sig[np.isfinite(sig)])) if np.isfinite(sig).any() else float("nan"),
        "at_centre_px": float(centre),
    }


def projection_at(intrinsics, covariance, pixels, names: tuple[str, ...] = INTRINSIC_NAMES) -> np.ndarray:
    """One-sigma (major axis, px) of the projection uncertainty at the given pixels (``covariance`` of ``names``)."""
    names = tuple(names)
    covariance = _checked(covariance, names)
    n = pixels_to_normalized(intrinsics, np.asarray(pixels, float))
    _, d_int, _ = project_lens_jacobian(intrinsics, np.column_stack([n, np.ones(len(n))]), names=names)
    cov = np.einsum("nik,kl,njl->nij", d_int, covariance, d_int)
    return np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
