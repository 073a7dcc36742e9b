"""Rotations: elementary axes, the sensor tilt, Rodrigues vectors and Euler angles.

Conventions are those of docs/model.md section 2:

* ``Rx(a) = [[1,0,0],[0,cos a,-sin a],[0,sin a,cos a]]``,
  ``Ry(a) = [[cos a,0,sin a],[0,1,0],[-sin a,0,cos a]]``, ``Rz`` likewise.
* Sensor tilt ``R(rho, sigma) = Ry(sigma) @ Rx(rho)`` (paper Eq. 1).
* Extrinsic Euler angles ``S = Rz(psi) @ Ry(phi) @ Rx(theta)``.
* Poses are stored and optimised as Rodrigues vectors (axis times angle, radians).

All angles are in radians unless a name ends in ``_deg``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "tilt_matrix",
    "tilt_matrix_derivatives",
    "skew",
    "skew_stack",
    "rodrigues",
    "rodrigues_jacobian",
    "left_jacobian",
    "matrix_to_rodrigues",
    "euler_to_matrix",
    "matrix_to_euler",
    "nearest_rotation",
]


def rot_x(a: float) -> np.ndarray:
    """Rotation about x by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation about z by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tilt_matrix(rho: float, sigma: float) -> np.ndarray:
    """Sensor tilt ``R = Ry(sigma) @ Rx(rho)`` (paper Eq. 1), radians."""
    return rot_y(sigma) @ rot_x(rho)


def tilt_matrix_derivatives(rho: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(dR/drho, dR/dsigma)`` of :func:`tilt_matrix`."""
    cr, sr = np.cos(rho), np.sin(rho)
    cs, ss = np.cos(sigma), np.sin(sigma)
    drx = np.array([[0.0, 0.0, 0.0], [0.0, -sr, -cr], [0.0, cr, -sr]])
    dry = np.array([[-ss, 0.0, cs], [0.0, 0.0, 0.0], [-cs, 0.0, -ss]])
    return rot_y(sigma) @ drx, dry @ rot_x(rho)


def skew(w) -> np.ndarray:
    """Cross-product matrix ``[w]_x`` so that ``skew(w) @ p == cross(w, p)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def skew_stack(v: np.ndarray) -> np.ndarray:
    """``[v]x`` of every vector of a ``(..., 3)`` array, ``(..., 3, 3)``."""
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return k


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector (axis * angle, radians): ``(3,) -> (3, 3)``, ``(..., 3) -> (..., 3, 3)``.

    ``R = I + sin t / t [v]x + (1 - cos t) / t^2 [v]x^2``, ``t = |v|``; the Taylor series below ``t = 1e-4``.
    """
    v = np.asarray(rvec, dtype=float)
    t2 = np.sum(v * v, axis=-1)[..., None, None]
    small = t2 < 1e-8
    t = np.sqrt(np.where(small, 1.0, t2))
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / np.where(small, 1.0, t2))
    k = skew_stack(v)
    return np.eye(3) + a * k + b * (k @ k)


def rodrigues_jacobian(rvec: np.ndarray) -> np.ndarray:
    """Derivatives ``dR/dv_i`` of :func:`rodrigues`, shape ``(3, 3, 3)`` indexed ``[i]``.

    Closed form of Gallego & Yezzi (2015), ``dR/dv_i = (v_i [v]x + [v x (I - R) e_i]x) R / |v|^2``,
    with its first-order limit ``[e_i]x + ([e_i]x [v]x + [v]x [e_i]x) / 2`` near the identity.
    """
    v = np.asarray(rvec, dtype=float).reshape(3)
    theta2 = float(v @ v)
    kv = skew(v)
    out = np.empty((3, 3, 3))
    if theta2 < 1e-16:
        for i in range(3):
            ki = skew(np.eye(3)[i])
            out[i] = ki + 0.5 * (ki @ kv + kv @ ki)
        return out
    r = rodrigues(v)
    # column i of (I - R) crossed with v: kv @ (I - R) gives v x (I - R) e_i as its columns
    c = kv @ (np.eye(3) - r)
    for i in range(3):
        out[i] = (v[i] * kv + skew(c[:, i])) @ r / theta2
    return out


def left_jacobian(rvec: np.ndarray) -> np.ndarray:
    """Left Jacobian ``J_l`` of SO(3): ``rodrigues(v + dv) = exp([J_l(v) dv]x) rodrigues(v)`` to first order.

    ``J_l = I + (1 - cos t) / t^2 [v]x + (t - sin t) / t^3 [v]x^2`` with ``t = |v|`` (the Taylor series
    below ``t = 1e-3``); ``(3,) -> (3, 3)``, ``(..., 3) -> (..., 3, 3)``.
    """
    v = np.asarray(rvec, dtype=float)
    t2 = np.sum(v * v, axis=-1)[..., None, None]
    small = t2 < 1e-6
    t2s = np.where(small, 1.0, t2)
    t = np.sqrt(t2s)
    a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / t2s)
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / (t2s * t))
    k = skew_stack(v)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_rodrigues(r: np.ndarray) -> np.ndarray:
    """Rodrigues vector of a rotation matrix (via the quaternion, stable near 0 and pi).

    Shepperd's method: of the four ways to the quaternion, the one through its largest component.
    ``(3, 3) -> (3,)``, ``(..., 3, 3) -> (..., 3)``.
    """
    r = np.asarray(r, dtype=float)
    m = r.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    d = np.diagonal(m, axis1=1, axis2=2)
    big = 0.5 * np.sqrt(np.maximum(1.0 + np.column_stack([tr, 2.0 * d - tr[:, None]]), 1e-300))  # 2|w|, 2|x|...
    i = np.argmax(np.column_stack([tr, d]), axis=1)
    anti = np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], axis=1)
    sym = np.stack([m[:, 1, 0] + m[:, 0, 1], m[:, 2, 0] + m[:, 0, 2], m[:, 2, 1] + m[:, 1, 2]], axis=1)  # xy xz yz
    q = np.empty((len(m), 4))  # (w, x, y, z) times 4 * the chosen component
    q[:, 0] = np.choose(i, [4 * big[:, 0] ** 2, anti[:, 0], anti[:, 1], anti[:, 2]])
    q[:, 1] = np.choose(i, [anti[:, 0], 4 * big[:, 1] ** 2, sym[:, 0], sym[:, 1]])
    q[:, 2] = np.choose(i, [anti[:, 1], sym[:, 0], 4 * big[:, 2] ** 2, sym[:, 2]])
    q[:, 3] = np.choose(i, [anti[:, 2], sym[:, 1], sym[:, 2], 4 * big[:, 3] ** 2])
    q /= 4.0 * big[np.arange(len(m)), i][:, None]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    s = np.linalg.norm(q[:, 1:], axis=1)
    angle = np.where(s < 1e-15, 2.0, 2.0 * np.arctan2(s, q[:, 0]) / np.where(s < 1e-15, 1.0, s))
    return (q[:, 1:] * angle[:, None]).reshape(r.shape[:-2] + (3,))


def euler_to_matrix(theta: float, phi: float, psi: float) -> np.ndarray:
    """``S = Rz(psi) @ Ry(phi) @ Rx(theta)`` (docs/model.md section 2), radians."""
    return rot_z(psi) @ rot_y(phi) @ rot_x(theta)


def matrix_to_euler(s: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix`: ``(theta, phi, psi)`` in radians."""
    phi = -np.arcsin(np.clip(s[2, 0], -1.0, 1.0))
    theta = np.arctan2(s[2, 1], s[2, 2])
    psi = np.arctan2(s[1, 0], s[0, 0])
    return np.array([theta, phi, psi])


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation matrix closest to ``m`` in the Frobenius norm (SVD projection); ``(..., 3, 3)``."""
    u, _, vt = np.linalg.svd(np.asarray(m, float))
    u = u.copy()
    u[..., :, 2] *= np.sign(np.linalg.det(u @ vt))[..., None]
    return u @ vt
