"""Symmetric clothoid-arc-clothoid transitions between two straight lines.

Canonical frame: the transition starts at the origin heading along +x with curvature 0 and turns
left by ``dpsi`` (0 < dpsi < pi). Each clothoid has sharpness ``sigma`` (curvature per metre);
the arc in between has curvature ``kappa``. When ``dpsi < kappa**2 / sigma`` the arc vanishes and
two clothoids meet at the peak curvature ``sqrt(sigma * dpsi)``. Points come from the Fresnel
integrals: a clothoid of sharpness sigma is (a C(s/a), a S(s/a)) with a = sqrt(pi / sigma).
Right turns are the mirror image (y -> -y). All functions are vectorised over transitions.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import fresnel

G0 = 9.80665


def sharpness_from_roll_rate(speed_mps: float, roll_rate_dps: float) -> float:
    """Curvature sharpness sigma (1/m^2) a roll-rate limit allows at a speed: sigma = g * p / v^3."""
    return G0 * np.radians(roll_rate_dps) / speed_mps**3


def transition_params(dpsi: np.ndarray, kappa: np.ndarray | float, sigma: float) -> tuple[np.ndarray, ...]:
    """Clothoid length, arc length, peak curvature and total length for |turn| ``dpsi`` (rad)."""
    dpsi = np.abs(np.asarray(dpsi, dtype=float))
    kappa = np.broadcast_to(np.asarray(kappa, dtype=float), dpsi.shape)
    full = dpsi >= kappa**2 / sigma
    lc = np.where(full, kappa / sigma, np.sqrt(dpsi / sigma))
    kp = np.where(full, kappa, sigma * lc)
    la = np.where(full, dpsi / np.where(kappa > 0, kappa, 1.0) - kappa / sigma, 0.0)
    la = np.maximum(la, 0.0)
    return lc, la, kp, 2.0 * lc + la


@functools.cache
def gauss_legendre() -> tuple[np.ndarray, np.ndarray]:
    """The four-point Gauss-Legendre nodes and weights on [-1, 1], made on first use (only wind needs
    them: numpy.polynomial is not imported by a still-air plan)."""
    return np.polynomial.legendre.leggauss(4)


def heading_quadrature(dpsi: np.ndarray, kappa: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes of each transition for integrals over its arc length.

    Returns (heading, weight), shape (n, 12): four nodes on each clothoid and on the arc; heading
    relative to the start (signed like ``dpsi``), weights in metres (they sum to the length).
    Integrands that depend on the heading alone (e.g. 1 / ground speed) are integrated to about
    1e-9 relative for turns up to 170 deg.
    """
    sgn = np.sign(np.asarray(dpsi, float))
    a = np.abs(np.asarray(dpsi, float))
    lc, la, kp, ln = transition_params(a, kappa, sigma)
    nodes, weights = gauss_legendre()
    u = 0.5 * (nodes + 1.0)  # nodes on [0, 1]
    w = 0.5 * weights
    s1 = lc[:, None] * u  # first clothoid, from its start
    h1 = 0.5 * sigma * s1**2
    h2 = (0.5 * sigma * lc**2)[:, None] + kp[:, None] * (la[:, None] * u)  # arc
    s3 = lc[:, None] * (1.0 - u)  # second clothoid, distance to its end
    h3 = a[:, None] - 0.5 * sigma * s3**2
    head = np.concatenate([h1, h2, h3], axis=1) * sgn[:, None]
    wts = np.concatenate([lc[:, None] * w, la[:, None] * w, lc[:, None] * w], axis=1)
    return head, wts


def _clothoid(s: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.sqrt(np.pi / sigma)
    sf, cf = fresnel(s / a)
    return a * cf, a * sf


def canonical_points(s: np.ndarray, dpsi: np.ndarray, kappa: np.ndarray, sigma: float) -> tuple[np.ndarray, ...]:
    """Points of left-turning transitions at arc lengths ``s`` (arrays broadcast together).

    Returns x, y, heading (rad, relative to the start heading) and curvature (1/m).
    """
    s, dpsi, kappa = np.broadcast_arrays(np.asarray(s, float), np.abs(np.asarray(dpsi, float)),
                                         np.asarray(kappa, float))
    return grouped_points(s.ravel(), np.arange(s.size), dpsi.ravel(), kappa.ravel(), sigma, shape=s.shape)


def grouped_points(s: np.ndarray, owner: np.ndarray, dpsi: np.ndarray, kappa: np.ndarray, sigma: float,
                   shape: tuple | None = None) -> tuple[np.ndarray, ...]:
    """Points at arc lengths ``s[i]`` of transition ``owner[i]`` (per-transition ``dpsi``, ``kappa``).

    The per-transition constants are computed once per transition and the Fresnel integrals only
    for the samples on a clothoid, so sampling many points of few transitions is cheap.
    """
    dpsi = np.abs(np.asarray(dpsi, float))
    kappa = np.asarray(kappa, float)
    lc, la, kp, ltot = transition_params(dpsi, kappa, sigma)
    x1, y1 = _clothoid(lc, sigma)
    th1 = 0.5 * sigma * lc**2
    xm, ym, _ = _arc(x1, y1, th1, kp, 0.5 * la)
    hx, hy = np.cos(0.5 * dpsi), np.sin(0.5 * dpsi)
    dot = xm * hx + ym * hy
    xe, ye = 2 * dot * hx, 2 * dot * hy
    o = np.asarray(owner)
    s = np.clip(np.asarray(s, float), 0.0, ltot[o])
    lco, lao = lc[o], la[o]
    in1 = s <= lco
    in3 = (s >= lco + lao) & ~in1
    mid = ~in1 & ~in3
    x = np.empty_like(s)
    y = np.empty_like(s)
    th = np.empty_like(s)
    k = np.empty_like(s)
    if in1.any():
        s1 = s[in1]
        x[in1], y[in1] = _clothoid(s1, sigma)
        th[in1] = 0.5 * sigma * s1**2
        k[in1] = sigma * s1
    if mid.any():
        om = o[mid]
        ax, ay, ath = _arc(x1[om], y1[om], th1[om], kp[om], s[mid] - lc[om])
        x[mid], y[mid], th[mid] = ax, ay, ath
        k[mid] = kp[om]
    if in3.any():
        o3 = o[in3]
        sp = ltot[o3] - s[in3]
        qx, qy = _clothoid(sp, sigma)
        c, sn = np.cos(dpsi[o3]), np.sin(dpsi[o3])
        # the mirror of clothoid 1 seen backwards from the end point: E - R(dpsi) (qx, -qy)
        x[in3] = xe[o3] - (c * qx + sn * qy)
        y[in3] = ye[o3] - (sn * qx - c * qy)
        th[in3] = dpsi[o3] - 0.5 * sigma * sp**2
        k[in3] = sigma * sp
    if shape is not None:
        return x.reshape(shape), y.reshape(shape), th.reshape(shape), k.reshape(shape)
    return x, y, th, k


def _arc(x1, y1, th1, kp, u):
    th = th1 + kp * u
    x = x1 + (np.sin(th) - np.sin(th1)) / kp
    y = y1 - (np.cos(th) - np.cos(th1)) / kp
    return x, y, th


def tangent_distance(dpsi: np.ndarray, kappa: np.ndarray | float, sigma: float) -> np.ndarray:
    """Distance D from the crossing of the two lines to either end of the transition.

    The transition leaves the first line at C - D*d1 and joins the second at C + D*d2.
    """
    dpsi = np.abs(np.asarray(dpsi, dtype=float))
    kappa = np.broadcast_to(np.asarray(kappa, dtype=float), dpsi.shape)
    lc, la, kp, _ = transition_params(dpsi, kappa, sigma)
    x1, y1 = _clothoid(lc, sigma)
    th1 = 0.5 * sigma * lc**2
    xm, ym, _ = _arc(x1, y1, th1, kp, 0.5 * la)
    h = 0.5 * dpsi
    return (xm * np.cos(h) + ym * np.sin(h)) / np.cos(h)


def world_points_grouped(start_xy: np.ndarray, start_angle: np.ndarray, dpsi_signed: np.ndarray,
                         kappa: np.ndarray, sigma: float, s: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, ...]:
    """World points at ``s[i]`` of transition ``owner[i]``; per-transition start, angle, turn, curvature."""
    x, y, th, k = grouped_points(s, owner, dpsi_signed, kappa, sigma)
    sgn = np.sign(dpsi_signed)[owner]
    y = y * sgn
    th = th * sgn
    k = k * sgn
    a = start_angle[owner]
    c, sn = np.cos(a), np.sin(a)
    wx = start_xy[owner, 0] + c * x - sn * y
    wy = start_xy[owner, 1] + sn * x + c * y
    return wx, wy, a + th, k


def world_points(start_xy: np.ndarray, start_angle: np.ndarray, dpsi_signed: np.ndarray, kappa: np.ndarray,
                 sigma: float, s: np.ndarray) -> tuple[np.ndarray, ...]:
    """Transition points in the world frame. ``dpsi_signed`` > 0 turns left (CCW)."""
    x, y, th, k = canonical_points(s, dpsi_signed, kappa, sigma)
    sgn = np.sign(dpsi_signed)
    y = y * sgn
    th = th * sgn
    k = k * sgn
    c, sn = np.cos(start_angle), np.sin(start_angle)
    wx = start_xy[..., 0] + c * x - sn * y
    wy = start_xy[..., 1] + sn * x + c * y
    return wx, wy, start_angle + th, k
