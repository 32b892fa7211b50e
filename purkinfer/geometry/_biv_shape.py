"""Analytic biventricular shape: truncated ellipsoidal LV and RV shells, in the heart's local frame.

Local frame (mm): ``z`` is the LV long axis pointing from apex to base, the base is the plane
``z = 0`` (tissue at ``z <= 0``); ``x`` points from the LV axis towards the centre of the septum
and the RV; ``y = z × x``.

- LV cavity: spheroid centred at ``(0, 0, -lv_center_depth)``, radius ``lv_endo_radius``,
  long semi-axis ``lv_endo_length``. LV epicardium: the same with ``+ lv_wall`` (radius) and
  ``+ lv_apex_wall`` (long axis).
- RV: a triaxial ellipsoid centred at ``(rv_offset, 0, -lv_center_depth)`` with semi-axes
  ``rv_endo_axes``; the RV cavity is the part of it outside the LV epicardium (a crescent that
  wraps the septum); the RV free wall is the shell between it and the same ellipsoid grown by
  ``rv_wall`` on every semi-axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BiventricleShape:
    """Dimensions (mm) of the synthetic biventricle; defaults are of adult size."""

    lv_center_depth: float = 10.0
    lv_endo_radius: float = 22.0
    lv_endo_length: float = 64.0
    lv_wall: float = 10.0
    lv_apex_wall: float = 8.0
    rv_offset: float = 24.0
    rv_endo_axes: tuple[float, float, float] = (30.0, 38.0, 56.0)
    rv_wall: float = 4.0

    # ------------------------------------------------------------------ ellipsoids
    @property
    def center(self) -> np.ndarray:
        return np.array([0.0, 0.0, -self.lv_center_depth])

    @property
    def rv_center(self) -> np.ndarray:
        return np.array([self.rv_offset, 0.0, -self.lv_center_depth])

    @property
    def lv_endo(self) -> np.ndarray:
        r = self.lv_endo_radius
        return np.array([r, r, self.lv_endo_length])

    @property
    def lv_epi(self) -> np.ndarray:
        r = self.lv_endo_radius + self.lv_wall
        return np.array([r, r, self.lv_endo_length + self.lv_apex_wall])

    @property
    def rv_endo(self) -> np.ndarray:
        return np.array(self.rv_endo_axes, float)

    @property
    def rv_epi(self) -> np.ndarray:
        return self.rv_endo + self.rv_wall

    def surfaces(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Name -> (centre (3,), semi-axes (3,)) of the four ellipsoids."""
        return {
            "lv_endo": (self.center, self.lv_endo),
            "lv_epi": (self.center, self.lv_epi),
            "rv_endo": (self.rv_center, self.rv_endo),
            "rv_epi": (self.rv_center, self.rv_epi),
        }

    # ------------------------------------------------------------------ implicit solid
    def terms(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """First-order signed distances (mm, negative inside) to each ellipsoid and the base."""
        out = {name: ellipsoid_distance(x, c, a) for name, (c, a) in self.surfaces().items()}
        out["base"] = x[..., 2].copy()
        return out

    def phi(self, x: np.ndarray) -> np.ndarray:
        """Signed function of the myocardium (negative inside, ~mm near the boundary)."""
        t = self.terms(x)
        return _combine(t)

    def project(self, x: np.ndarray, iterations: int = 40) -> np.ndarray:
        """Project points near the myocardial boundary onto it (Newton on the active surface)."""
        x = np.array(x, float)
        for _ in range(iterations):
            t = self.terms(x)
            stack = np.stack([_outer(t), -t["lv_endo"], -_rv_cavity(t), t["base"]])
            active = np.argmax(stack, axis=0)
            step = np.zeros_like(x)
            for k in range(4):
                m = active == k
                if not m.any():
                    continue
                xm = x[m]
                if k == 0:
                    which = np.where(t["lv_epi"][m] <= t["rv_epi"][m], "lv_epi", "rv_epi")
                    for name in ("lv_epi", "rv_epi"):
                        mm = which == name
                        c, a = self.surfaces()[name]
                        step_m = _newton_step(xm[mm], c, a)
                        idx = np.flatnonzero(m)[mm]
                        step[idx] = step_m
                elif k == 1:
                    c, a = self.surfaces()["lv_endo"]
                    step[m] = _newton_step(xm, c, a)
                elif k == 2:
                    # RV cavity = inside rv_endo and outside lv_epi: active piece is the larger term
                    use_rv = t["rv_endo"][m] >= -t["lv_epi"][m]
                    idx = np.flatnonzero(m)
                    c, a = self.surfaces()["rv_endo"]
                    step[idx[use_rv]] = _newton_step(xm[use_rv], c, a)
                    c, a = self.surfaces()["lv_epi"]
                    step[idx[~use_rv]] = _newton_step(xm[~use_rv], c, a)
                else:
                    step[m, 2] = -xm[:, 2]
            x = x + step
        return x

    # ------------------------------------------------------------------ analytic coordinates
    def lv_layer(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(radius, long semi-axis) of the LV wall layer at fractional depth ``w`` (0 endo, 1 epi)."""
        en, ep = self.lv_endo, self.lv_epi
        return en[0] + w * (ep[0] - en[0]), en[2] + w * (ep[2] - en[2])

    def lv_depth(self, x: np.ndarray) -> np.ndarray:
        """(P,) fractional depth ``w`` of the LV-wall layer (spheroid family) through each point."""
        rho2 = x[:, 0] ** 2 + x[:, 1] ** 2
        dz2 = (x[:, 2] - self.center[2]) ** 2

        def f(w):
            r, length = self.lv_layer(w)
            return rho2 / r**2 + dz2 / length**2 - 1.0

        return _bisect_decreasing(f, len(x), -1.0, 3.0)

    def rv_layer(self, w: np.ndarray) -> np.ndarray:
        """(P, 3) semi-axes of the RV free-wall layer at fractional depth ``w`` (0 endo, 1 epi)."""
        return self.rv_endo[None, :] + np.asarray(w, float)[:, None] * self.rv_wall

    def rv_depth(self, x: np.ndarray) -> np.ndarray:
        """(P,) fractional depth ``w`` of the RV-wall layer (confocal-free offset family)."""
        u = x - self.rv_center
        lo = -0.9 * self.rv_endo.min() / self.rv_wall

        def f(w):
            return np.sum((u / self.rv_layer(w)) ** 2, axis=1) - 1.0

        return _bisect_decreasing(f, len(x), lo, 40.0)

    def junction_angle(self, z: np.ndarray, surface: str = "rv_endo", levels: int = 401, hold: bool = True) -> np.ndarray:
        """Half-angle (rad) about the LV axis, measured from ``+x``, of the RV insertion at height ``z``.

        It is where the RV ellipsoid ``surface`` (``"rv_endo"``: the RV cavity's insertion, or
        ``"rv_epi"``) meets the LV epicardium. Outside the heights where they meet, the value at the
        nearest such height is used (``hold``) or NaN.
        """
        levels = np.linspace(self.center[2] - self.lv_epi[2], 0.0, levels)
        ep, rv = self.lv_epi, getattr(self, surface)
        s_lv = np.sqrt(np.clip(1 - ((levels - self.center[2]) / ep[2]) ** 2, 0, None))
        s_rv = np.sqrt(np.clip(1 - ((levels - self.center[2]) / rv[2]) ** 2, 0, None))
        r = ep[0] * s_lv
        ok = (s_rv > 1e-6) & (((r - self.rv_offset) / np.maximum(rv[0] * s_rv, 1e-9)) ** 2 < 1)
        if not ok.any():
            raise ValueError("the RV cavity does not meet the LV epicardium")

        def g(phi):
            return -(
                ((r * np.cos(phi) - self.rv_offset) / np.maximum(rv[0] * s_rv, 1e-9)) ** 2
                + (r * np.sin(phi) / np.maximum(rv[1] * s_rv, 1e-9)) ** 2
                - 1.0
            )

        ang = _bisect_decreasing(g, len(levels), 0.0, np.pi)
        if not hold:
            return np.interp(z, levels, np.where(ok, ang, np.nan), left=np.nan, right=np.nan)
        first = np.argmax(ok)
        ang[:first] = ang[first]
        last = len(ok) - 1 - np.argmax(ok[::-1])
        ang[last + 1 :] = ang[last]
        return np.interp(z, levels, ang)


def ellipsoid_foot(x: np.ndarray, center: np.ndarray, axes: np.ndarray, iterations: int = 16) -> np.ndarray:
    """(P, 3) nearest point of the ellipsoid to each point (inside or outside).

    The foot is ``c + a_i^2 u_i / (t + a_i^2)``, ``u = x - c``, with ``t`` the largest root of the
    convex, decreasing ``F(t) = sum((a_i u_i / (t + a_i^2))^2) - 1`` (Eberly's method). Newton's
    method started left of the root (where ``F >= 0``) climbs to it monotonically, without overshoot.
    """
    u = x - center
    a2 = axes**2
    # keep every component off exactly zero so the secular function has its pole at -min(a^2)
    u = np.where(u == 0, 1e-9 * axes, u)
    au2 = (axes * u) ** 2
    # F(t) >= each single term - 1, so the root lies right of where any term equals 1
    t = np.max(-a2 + axes * np.abs(u), axis=1)
    for _ in range(iterations):
        q = 1.0 / (t[:, None] + a2)
        r = au2 * q * q
        f = r.sum(axis=1) - 1.0
        df = -2.0 * (r * q).sum(axis=1)
        t = t - f / df
    return center + a2 * u / (t[:, None] + a2)


def sample_ellipsoid(center: np.ndarray, axes: np.ndarray, spacing: float, z_max: float = 0.0) -> np.ndarray:
    """(P, 3) points on an ellipsoid, no two neighbours farther apart than ~``spacing`` (mm).

    Rings of constant parametric polar angle (from the ``-z`` pole); only points with
    ``z <= z_max`` are returned.
    """
    a, b, c = axes
    n_theta = int(np.ceil(np.pi * max(a, b, c) / spacing)) + 1
    theta = np.linspace(0.0, np.pi, n_theta)
    z = center[2] - c * np.cos(theta)
    theta = theta[z <= z_max + 1e-9]
    n_phi = np.maximum(np.ceil(2 * np.pi * max(a, b) * np.sin(theta) / spacing).astype(int), 1)
    th = np.repeat(theta, n_phi)
    start = np.repeat(np.cumsum(n_phi) - n_phi, n_phi)
    ph = 2 * np.pi * (np.arange(len(th)) - start) / np.repeat(n_phi, n_phi)
    pts = np.stack([a * np.sin(th) * np.cos(ph), b * np.sin(th) * np.sin(ph), -c * np.cos(th)], axis=1)
    return pts + center


def _bisect_decreasing(f, n, lo, hi, iterations: int = 60) -> np.ndarray:
    """Vectorised bisection for the root of ``f`` (decreasing in its argument) in ``[lo, hi]``."""
    lo = np.full(n, float(lo))
    hi = np.full(n, float(hi))
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0
        lo = np.where(pos, mid, lo)
        hi = np.where(pos, hi, mid)
    return 0.5 * (lo + hi)


def _outer(t):
    return np.minimum(t["lv_epi"], t["rv_epi"])


def _rv_cavity(t):
    return np.maximum(t["rv_endo"], -t["lv_epi"])


def _combine(t):
    return np.maximum.reduce([_outer(t), -t["lv_endo"], -_rv_cavity(t), t["base"]])


def ellipsoid_function(x: np.ndarray, center: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Algebraic ellipsoid function ``sum(((x - c) / a)^2) - 1`` (negative inside)."""
    u = (x - center) / axes
    return np.einsum("...i,...i->...", u, u) - 1.0


def ellipsoid_distance(x: np.ndarray, center: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """First-order signed distance ``f / |grad f|`` (mm); exact on the surface to first order."""
    u = (x - center) / axes
    f = np.einsum("...i,...i->...", u, u) - 1.0
    g = 2.0 * u / axes
    return f / np.maximum(np.linalg.norm(g, axis=-1), 1e-12)


def ellipsoid_normal(x: np.ndarray, center: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(P, 3) unit outward normal of the ellipsoid family through ``x`` (gradient direction)."""
    g = (x - center) / axes**2
    return g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-300)


def _newton_step(x, center, axes):
    u = (x - center) / axes
    f = np.einsum("ij,ij->i", u, u) - 1.0
    g = 2.0 * u / axes
    return -(f / np.maximum(np.einsum("ij,ij->i", g, g), 1e-300))[:, None] * g
