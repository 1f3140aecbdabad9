"""The stability study's theory: each integrator's critical time step for a linearised
contact, one pair's and a packing's normal-mode network (:mod:`bagnold.scene.stability` has
the maps; the law registry, :meth:`bagnold.scene.laws.ForceLaw.linearised`, each contact's
spring and damping)."""

from __future__ import annotations

import math

import numpy as np

from bagnold.scene import contact_physics, laws, stability

# The Table I restitution is held as k_n varies: e depends on k_n and τ_n only through
# τ_n sqrt(k_n/m_eff) (linear exactly, Hertz at a given speed scale), so τ_n ∝ k_n^-1/2.
TABLE_I_KN = laws.TABLE_I_KN
PAIR_MASS = 0.5        # m_eff of two unit spheres


def scaled_tau_n(law: str, kn: float) -> float:
    """τ_n at stiffness k_n with Table I's restitution (τ_n ∝ k_n^-1/2)."""
    return laws.get(law).defaults.tau_n * math.sqrt(TABLE_I_KN / kn)


def critical_dt(integrator: str, omega: float, damping: float) -> float:
    """The smallest dt at which ``integrator``'s map for x'' = -ω² x - c x' has spectral
    radius > 1 (bisection on ρ(dt) - 1 from below the first unstable point found by a
    geometric scan; the maps of :func:`bagnold.scene.stability.spectral_radius`)."""
    scale = min([2.0 / omega] + ([1.0 / damping] if damping > 0 else []))
    grid = scale * np.geomspace(0.05, 20.0, 400)
    radius = [stability.spectral_radius(integrator, omega, damping, dt) for dt in grid]
    unstable = [k for k, r in enumerate(radius) if r > 1.0 + 1e-9]
    if not unstable:
        return math.inf
    k = unstable[0]
    lo, hi = (grid[k - 1] if k else 0.0), grid[k]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if stability.spectral_radius(integrator, omega, damping, mid) > 1.0 + 1e-9:
            hi = mid
        else:
            lo = mid
    return float(hi)


def pair_oscillator(law: str, kn: float, tau_n: float, overlap: float,
                    m_eff: float = PAIR_MASS, d_eff: float = 1.0) -> tuple[float, float]:
    """(ω, c) of one contact linearised at overlap δ (module docstring)."""
    spring, eta, _f = laws.get(law).linearised(kn, tau_n, m_eff, d_eff, max(overlap, 1e-12))
    return math.sqrt(spring / m_eff), eta / m_eff


def predicted_dt_crit(law: str, integrator: str, kn: float, tau_n: float,
                      overlap: float) -> float:
    """dt_crit of a unit-sphere pair at overlap δ (the linear law: any δ)."""
    omega, damping = pair_oscillator(law, kn, tau_n, overlap)
    return critical_dt(integrator, omega, damping)


def network_frequency(positions: np.ndarray, diameters: np.ndarray, masses: np.ndarray,
                      fixed: np.ndarray, box: tuple[float, float], dimension: int, law: str,
                      kn: float, tau_n: float) -> tuple[float, float, int]:
    """(ω_max, c/ω² ratio, contacts) of a packing's normal-spring network.

    The stiffness matrix K = Σ_contacts k_n(δ_ij) n nᵀ (the spring of each contact's normal
    force at its overlap; fixed particles held in place, so they add to the diagonal only;
    periodic in x, and in y in 3D), and ω_max² the largest eigenvalue of M^-1/2 K M^-1/2.
    The damping of the paper's laws is proportional to the spring contact by contact (linear:
    η = τ_n k, Hertz: η = 2/3 τ_n k), so the modes decouple with c = (η/k) ω²; the ratio is
    returned with ω_max. The preload's geometric stiffness (F/d per contact, ~δ k) is left out.
    """
    entry = laws.get(law)
    mobile = np.flatnonzero(~fixed)
    index = -np.ones(len(positions), dtype=int)
    index[mobile] = np.arange(len(mobile))
    dims = 3 if dimension == 3 else 2
    axes = [0, 1, 2] if dimension == 3 else [0, 2]
    size = dims * len(mobile)
    stiffness = np.zeros((size, size))
    ratio = 0.0
    contacts = 0
    for a in range(len(positions)):
        delta = positions[a + 1:] - positions[a]
        delta[:, 0] -= box[0] * np.round(delta[:, 0] / box[0])
        if dimension == 3:
            delta[:, 1] -= box[1] * np.round(delta[:, 1] / box[1])
        dist = np.linalg.norm(delta, axis=1)
        reach = 0.5 * (diameters[a] + diameters[a + 1:])
        for off in np.flatnonzero(dist < reach):
            b = a + 1 + off
            if fixed[a] and fixed[b]:
                continue
            d_eff = contact_physics.effective_diameter(diameters[a], diameters[b])
            overlap = float(reach[off] - dist[off])
            m_eff = contact_physics.effective_mass(masses[a], None if fixed[b] else masses[b]) \
                if not fixed[a] else masses[b]
            spring, eta, _f = entry.linearised(kn, tau_n, m_eff, d_eff, overlap)
            ratio = max(ratio, eta / spring if spring > 0 else 0.0)
            n = (delta[off] / dist[off])[axes]
            block = spring * np.outer(n, n)
            for p, q, sign in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
                if fixed[p] or fixed[q]:
                    continue
                i, j = index[p] * dims, index[q] * dims
                stiffness[i:i + dims, j:j + dims] += sign * block
            contacts += 1
    if not contacts:
        return 0.0, 0.0, 0
    scale = 1.0 / np.sqrt(np.repeat(masses[mobile], dims))
    dynamical = stiffness * scale[:, None] * scale[None, :]
    top = float(np.linalg.eigvalsh(dynamical)[-1])
    return math.sqrt(max(top, 0.0)), ratio, contacts
