"""Coarse graining as MercuryCG users expect it, on constructed configurations with known fields.

Kernels: slab, Gaussian and Lucy (MercuryCG's default) for depth profiles; the same three on an
x-z grid (periodic in x, averaged over y); time-resolved fields at a stride; the field files a
run directory gets, and ``bagnold analyze``'s flags.

Tolerances, where not exact to rounding (1e-12, as in test_profiles):

* Uniform density is a cubic lattice of spacing 1, translated through its period over several
  snapshots (``shifted_lattice``): the average of ``n`` translations by ``1/n`` removes every
  Fourier component of the lattice sum below ``2 pi n``. The Gaussian (``w = 1.5``) needs no
  shift (Poisson sum ``exp(-2 pi^2 w^2) ~ 1e-19``); the Lucy polynomial is only C2 (its
  transform decays as ``k^-4``), so the depth Lucy gets 8 shifts (measured residual 2e-9 for
  ``c = 3``, tested to 1e-8) and the 2D Lucy 4 x 4 shifts (2e-6, tested to 1e-5).
* Mass conservation integrates the density over the stations or nodes: exact for slabs; the
  trapezoid rule on Gaussian stations is exact to rounding; on Lucy stations ``c/40`` apart its
  error is O((h/c)^4) from the kernel's third-derivative jumps (measured 1.2e-9, tested to
  1e-8), and the node sum of the 2D Lucy at ``dx = c/6`` errs by 6e-6 (tested to 2e-5).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from scipy import integrate

from bagnold.analysis import analyze_run_dir
from bagnold.analysis.coarse_grain import (
    FIELD_FILES,
    GRID_FIELD_NAMES,
    XZGrid,
    _lucy_line_integral,
    compute_xz_fields,
    read_field_metadata,
    select_window,
    time_resolved_fields,
    write_fields,
    xz_moments,
)
from bagnold.analysis.profiles import (
    FIELD_NAMES,
    LUCY_FORMS,
    GaussianKernel,
    LucyKernel,
    SlabKernel,
    compute_profiles,
    lucy,
    make_kernel,
    particle_volume,
)
from bagnold.cli import main
from bagnold.manifest import WRITTEN_LATER, verify_manifest, write_manifest
from bagnold.rundir import Snapshot
from tests.analysis import test_bulk
from tests.analysis.test_profiles import (
    assert_exact,
    column_at_rest,
    cubic_lattice,
    make_snapshot,
)

C = 3.0  # Lucy cutoff of the lattice tests, three lattice spacings
# Quadrature references ask for 1e-14 and may warn that rounding limits them there.
pytestmark = pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")


def shifted_lattice(shifts_x: int, shifts_z: int, *, nx: int = 4, ny: int = 4, layers: int = 30,
                    velocity: float = 0.0) -> list[Snapshot]:
    """A cubic lattice (spacing 1, unit spheres, unit masses) translated by (i/shifts_x, 0,
    j/shifts_z) in successive snapshots; v_x = ``velocity`` z."""
    base = cubic_lattice(1.0, nx, ny, layers, z0=0.0)
    snaps = []
    for i in range(shifts_x):
        for j in range(shifts_z):
            positions = base + np.array([i / shifts_x, 0.0, j / shifts_z])
            positions[:, 0] %= nx
            velocities = np.column_stack([velocity * positions[:, 2], np.zeros((len(base), 2))])
            snaps.append(make_snapshot(positions, box=(float(nx), float(ny)),
                                       velocities=velocities, step=len(snaps)))
    return snaps


# ------------------------------------------------------------------------ the Lucy kernel


@pytest.mark.parametrize("dimension", [1, 2, 3])
def test_lucy_function_is_normalised_in_its_dimension(dimension: int) -> None:
    c = 1.7
    shell = {1: lambda r: 2.0, 2: lambda r: 2.0 * math.pi * r, 3: lambda r: 4.0 * math.pi * r * r}
    total = integrate.quad(lambda r: shell[dimension](r) * float(lucy(r, c, dimension)), 0.0, c,
                           epsabs=1e-14, epsrel=1e-14)[0]
    assert total == pytest.approx(1.0, abs=1e-13)
    assert float(lucy(c, c, dimension)) == 0.0 and float(lucy(2 * c, c, dimension)) == 0.0


@pytest.mark.parametrize("form", LUCY_FORMS)
def test_lucy_depth_kernel_normalisation_and_moments(form: str) -> None:
    c = 1.7
    kernel = LucyKernel(np.array([0.0, 1.0]), c, form)

    def quad(f) -> float:
        return integrate.quad(f, -c, c, points=[0.0], epsabs=1e-14, epsrel=1e-14)[0]

    assert quad(lambda u: float(kernel.psi(u))) == pytest.approx(1.0, abs=1e-13)
    assert math.sqrt(quad(lambda u: u * u * float(kernel.psi(u)))) == pytest.approx(
        kernel.standard_deviation, rel=1e-12)
    u = np.array([-2 * c, -0.3, 0.4, 2 * c])
    expected = [-0.5, -integrate.quad(lambda s: float(kernel.psi(s)), 0.0, 0.3)[0],
                integrate.quad(lambda s: float(kernel.psi(s)), 0.0, 0.4)[0], 0.5]
    np.testing.assert_allclose(kernel.integral(u), expected, rtol=1e-12, atol=1e-15)
    # The normalisation on the stations themselves: the sum over a fine uniform set of
    # stations, times their spacing, is 1 (trapezoid, O(h^4)).
    fine = LucyKernel.uniform(-2 * c, 2 * c, c, spacing=c / 200, form=form)
    assert np.sum(fine.psi(fine.stations - 0.123)) * (c / 200) == pytest.approx(1.0, abs=1e-9)


def test_projected_lucy_is_the_3d_lucy_integrated_over_the_plane() -> None:
    c = 1.3
    kernel = LucyKernel(np.array([0.0, 1.0]), c, "projected")
    assert kernel.standard_deviation == pytest.approx(c / math.sqrt(12.0), rel=1e-12)
    for z in (0.0, 0.21, 0.7, 1.1, 1.29):
        plane = integrate.quad(lambda rho, z=z: 2 * math.pi * rho * float(
            lucy(math.hypot(rho, z), c)), 0.0, math.sqrt(c * c - z * z), epsabs=1e-15,
            epsrel=1e-13)[0]
        assert float(kernel.psi(z)) == pytest.approx(plane, rel=1e-10, abs=1e-15)
    # MercuryCG's 1D Lucy: the Lucy polynomial normalised on the line
    one_d = LucyKernel(np.array([0.0, 1.0]), c)
    t = 0.37
    assert float(one_d.psi(t * c)) == pytest.approx(
        5.0 / (4.0 * c) * (1 + 3 * t) * (1 - t) ** 3, rel=1e-14)
    assert one_d.standard_deviation == pytest.approx(c * math.sqrt(2.0 / 21.0), rel=1e-12)


@pytest.mark.parametrize("dimension", [2, 3])
def test_lucy_segment_and_volume_deposits_are_exact(dimension: int) -> None:
    kernel = LucyKernel(np.linspace(-2.0, 2.5, 10), 1.3)
    psi = kernel.psi
    starts, ends = np.array([0.2, 0.0, -1.0]), np.array([0.9, 2e-4, 1.7])
    got = kernel.deposit_segments(starts, ends, np.eye(3))
    for j in range(3):
        low, high = sorted((starts[j], ends[j]))
        expected = [integrate.quad(lambda s, t=t: float(psi(t - s)), low, high,
                                   points=[t - 1.3, t, t + 1.3], epsabs=1e-15)[0] / (high - low)
                    for t in kernel.stations]
        np.testing.assert_allclose(got[:, j], expected, rtol=1e-9, atol=1e-13)
    radius, centre = 0.5, 0.1
    got = kernel.deposit_volumes(np.array([centre]), np.array([radius]), dimension,
                                 np.ones(1))[:, 0]

    def area(s: float) -> float:
        if dimension == 3:
            return math.pi * (radius**2 - s * s)
        return 2.0 * math.sqrt(max(radius**2 - s * s, 0.0))

    expected = [integrate.quad(lambda s, t=t: area(s) * float(psi(t - centre - s)), -radius,
                               radius, points=[t - centre + d for d in (-1.3, 0.0, 1.3)],
                               epsabs=1e-15, limit=200)[0] for t in kernel.stations]
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-13)


def test_lucy_and_truncated_gaussian_line_integrals_on_the_grid_are_exact() -> None:
    rng = np.random.default_rng(3)
    c = 1.3
    for _ in range(20):
        p, low = rng.uniform(0.0, 1.5), rng.uniform(-2.0, 1.0)
        high = low + rng.uniform(0.01, 2.0)
        chord = math.sqrt(max(c * c - p * p, 0.0))
        expected = integrate.quad(lambda u, p=p: float(lucy(math.hypot(p, u), c, 2)), low, high,
                                  points=[-chord, 0.0, chord], epsabs=1e-15)[0]
        got = float(_lucy_line_integral(np.array(p), np.array(low), np.array(high), c))
        assert got == pytest.approx(expected, rel=1e-10, abs=1e-15)
    # Every kernel's segment average, against quadrature along the segment (Gaussian cut at
    # MercuryCG's 3 w: its chord is clipped exactly; quadrature is told where the segment
    # crosses the cutoff circle of each periodic image).
    z = np.arange(-3.0, 4.0, 0.4)
    start, end = np.array([5.7, 0.3]), np.array([6.5, -0.4])  # crosses x = 6 = lx
    for grid in (XZGrid(6.0, 15, z, "lucy", 1.3), XZGrid(6.0, 15, z, "gaussian", 0.5, 3.0)):
        weights = grid.segment_weights([start[0]], [start[1]], [end[0]],
                                       [end[1]]).toarray()[:, 0]
        expected = [segment_average(grid, np.array([x, zk]), start, end)
                    for x in grid.x for zk in grid.z]
        np.testing.assert_allclose(weights, expected, rtol=1e-9, atol=1e-13)


def segment_average(grid: XZGrid, node: np.ndarray, start: np.ndarray,
                    end: np.ndarray) -> float:
    """``int_0^1 psi(node - (start + s (end - start))) ds`` by quadrature, periodic images."""
    images = [node + np.array([k * grid.lx, 0.0]) for k in (-1, 0, 1)]
    step = end - start
    breaks = []
    for image in images:  # |image - start - s step| = reach: a quadratic in s
        offset = start - image
        a, b, c = step @ step, 2.0 * step @ offset, offset @ offset - grid.reach**2
        disc = b * b - 4.0 * a * c
        if disc > 0.0:
            breaks += [s for s in ((-b - math.sqrt(disc)) / (2 * a),
                                   (-b + math.sqrt(disc)) / (2 * a)) if 0.0 < s < 1.0]

    def psi(s: float) -> float:
        point = start + s * step
        return sum(float(grid.kernel_value(np.array(np.sum((image - point) ** 2))))
                   for image in images)

    return integrate.quad(psi, 0.0, 1.0, points=breaks or None, limit=200, epsabs=1e-15,
                          epsrel=1e-12)[0]


# ---------------------------------------------------------------------- uniform density


def depth_kernel(kind: str, form: str = "1d") -> SlabKernel | GaussianKernel | LucyKernel:
    if kind == "slab":
        return SlabKernel(np.arange(-2.0, 33.0, 1.0))
    if kind == "gaussian":
        return GaussianKernel.uniform(-12.0, 42.0, 1.5, spacing=0.15)
    return LucyKernel.uniform(-5.0, 35.0, C, spacing=C / 40, form=form)


@pytest.mark.parametrize(("kind", "form", "shifts", "tolerance"),
                         [("slab", "1d", 1, 1e-12), ("gaussian", "1d", 1, 1e-12),
                          ("lucy", "1d", 8, 1e-8), ("lucy", "projected", 8, 1e-8)])
def test_uniform_density_depth_profiles(kind: str, form: str, shifts: int,
                                        tolerance: float) -> None:
    snaps = shifted_lattice(1, shifts, nx=3, ny=3)
    kernel = depth_kernel(kind, form)
    profiles = compute_profiles(snaps, kernel=kernel)
    z = kernel.stations
    reach = {"slab": 0.5, "gaussian": 8 * 1.5, "lucy": C}[kind]
    bulk = (z - reach > 0.5) & (z + reach < 28.5)
    assert bulk.sum() >= 5
    exact_phi = math.pi / 6.0
    np.testing.assert_allclose(profiles.value("phi")[bulk], exact_phi, rtol=tolerance)
    np.testing.assert_allclose(profiles.value("rho")[bulk], 1.0, rtol=tolerance)
    # Mass conservation: the integral of the density is the mass (per area 3 x 3).
    mass = sum(s.masses.sum() for s in snaps) / len(snaps)
    if kind == "slab":
        integral = np.sum(profiles.value("mass_density") * kernel.widths) * 9.0
        volume = np.sum(profiles.value("phi") * kernel.widths) * 9.0
    else:
        integral = np.trapezoid(profiles.value("mass_density"), z) * 9.0
        volume = np.trapezoid(profiles.value("phi"), z) * 9.0
    assert integral == pytest.approx(mass, rel=tolerance)
    assert volume == pytest.approx(mass * particle_volume(0.5, 3), rel=tolerance)


@pytest.mark.parametrize(("kind", "width", "shifts", "dx", "tolerance"),
                         [("slab", None, 1, 1.0, 1e-12), ("gaussian", 1.5, 1, 0.5, 1e-12),
                          ("lucy", C, 4, 0.5, 1e-5)])
def test_uniform_density_on_the_xz_grid(kind: str, width: float | None, shifts: int, dx: float,
                                        tolerance: float) -> None:
    snaps = shifted_lattice(shifts, shifts, nx=8, ny=1, layers=40)
    grid = XZGrid.uniform(8.0, -14.0, 54.0, dx, kernel=kind, width=width)
    fields = compute_xz_fields(snaps, grid)
    bulk = (grid.z - grid.reach > 0.5) & (grid.z + grid.reach < 38.5)
    assert bulk.sum() >= 3
    np.testing.assert_allclose(fields.value("phi")[:, bulk], math.pi / 6.0, rtol=tolerance)
    np.testing.assert_allclose(fields.value("count_density")[:, bulk], 1.0, rtol=tolerance)
    # Mass conservation: the node sum of the density times dx dz Ly is the mass.
    mass = snaps[0].masses.sum()
    integral = fields.value("mass_density").sum() * grid.dx * grid.dz * 1.0
    assert integral == pytest.approx(mass, rel=tolerance if kind != "lucy" else 2e-5)
    assert set(fields.table.columns) >= {"x", "z", *GRID_FIELD_NAMES,
                                         *(f"{n}_err" for n in GRID_FIELD_NAMES)}
    assert len(fields.table) == grid.nx * grid.nz


# ------------------------------------------------------------------------- linear shear


def sheared(gamma: float, layers: int = 40, step: int = 0) -> Snapshot:
    """Cubic lattice (spacing 1, layers at z = k + 1/2) moving with v_x = gamma z."""
    positions = cubic_lattice(1.0, 6, 4, layers, z0=0.5)
    velocities = np.column_stack([gamma * positions[:, 2], np.zeros((len(positions), 2))])
    return make_snapshot(positions, box=(6.0, 4.0), velocities=velocities, step=step)


@pytest.mark.parametrize("kind", ["slab", "gaussian", "lucy"])
def test_linear_shear_profile_is_recovered_with_its_gradient(kind: str) -> None:
    gamma = 0.37
    snap = sheared(gamma)
    # Stations on lattice planes or midway: the lattice is symmetric about each, so the
    # kernel-weighted mean height is the station's, exactly.
    kernel = {"slab": SlabKernel(np.arange(0.0, 41.0)),
              "gaussian": GaussianKernel(np.arange(13.0, 28.0, 0.5), 1.5),
              "lucy": LucyKernel(np.arange(4.0, 37.0, 0.5), C)}[kind]
    profiles = compute_profiles([snap], kernel=kernel)
    assert_exact(profiles.value("vx"), gamma * kernel.stations)
    assert_exact(profiles.value("shear_rate")[1:-1], np.full(kernel.size - 2, gamma))
    width = {"slab": None, "gaussian": 1.5, "lucy": C}[kind]
    grid = XZGrid.uniform(6.0, 0.0, 40.0, 1.0 if kind == "slab" else 0.5, kernel=kind,
                          width=width)
    fields = compute_xz_fields([snap], grid)
    inside = (grid.z - grid.reach > 0.0) & (grid.z + grid.reach < 40.0)
    assert inside.sum() >= 5
    vx = fields.value("vx")[:, inside]
    assert_exact(vx, np.broadcast_to(gamma * grid.z[inside], vx.shape))
    assert_exact(fields.value("shear_rate")[:, inside][:, 1:-1],
                 np.full((grid.nx, inside.sum() - 2), gamma))
    assert_exact(fields.value("vz")[:, inside], np.zeros(vx.shape), scale=gamma)


# ---------------------------------------------------------------- the grid: x periodicity


@pytest.mark.parametrize(("kind", "width"), [("slab", None), ("gaussian", 0.6), ("lucy", 1.5)])
@pytest.mark.parametrize("dimension", [2, 3])
def test_xz_grid_is_periodic_in_x(kind: str, width: float | None, dimension: int) -> None:
    snap, _ = column_at_rest(dimension, 23.0, np.random.default_rng(7))
    lx = snap.box[0]
    grid = XZGrid.uniform(lx, -6.0, 16.0, 0.25, kernel=kind, width=width, dz=0.37)
    reference = xz_moments(snap, grid)
    # A translation by whole nodes, wrapped into the box (contacts across x = 0 and x = lx
    # included), rolls the fields; unwrapped positions (x + lx) change nothing.
    for shift, wrap in ((3, True), (grid.nx - 5, True), (grid.nx, False)):
        positions = snap.positions.copy()
        positions[:, 0] += shift * grid.dx
        if wrap:
            positions[:, 0] %= lx
        moved = xz_moments(Snapshot(**{**snap.__dict__, "positions": positions}), grid)
        for name in ("mass", "volume", "momentum", "contact"):
            expected = np.roll(reference[name], shift, axis=0)
            assert_exact(moved[name], expected, scale=float(np.max(np.abs(expected))))
    # Nothing is lost across the boundary: the grid holds every particle's mass, and the
    # total "virial" sum f_a b_b of the contacts.
    ly = snap.box[1] if dimension == 3 else 1.0
    cell = grid.dx * grid.dz * ly
    mobile = ~snap.fixed
    inside = (snap.positions[mobile, 2] > grid.z[0] + grid.reach) & (
        snap.positions[mobile, 2] < grid.z[-1] - grid.reach)
    assert inside.all()
    # node sums of the C2 Lucy at dx = c/6, dz = c/4: measured 3.4e-5 at most
    tolerance = 1e-12 if kind != "lucy" else 1e-4
    assert reference["mass"].sum() * cell == pytest.approx(snap.masses[mobile].sum(),
                                                           rel=tolerance)
    keep = ~(snap.fixed[snap.contact_i] & snap.fixed[snap.contact_j])
    virial = np.einsum("ca,cb->ab", snap.contact_force[keep], snap.contact_branch[keep])
    np.testing.assert_allclose(reference["contact"].sum(axis=(0, 1)) * cell, virial,
                               rtol=tolerance, atol=tolerance * np.abs(virial).max())


def test_uniform_grid_tiles_the_period_and_refuses_bad_input() -> None:
    grid = XZGrid.uniform(8.0, 0.0, 3.0, 0.3, kernel="lucy", width=1.0)
    assert grid.nx == 27 and grid.dx == pytest.approx(8.0 / 27.0)
    assert grid.x[0] == pytest.approx(0.5 * grid.dx) and grid.x[-1] < 8.0
    slab = XZGrid.uniform(8.0, 0.2, 3.1, 1.0, kernel="slab", dz=0.5)
    np.testing.assert_allclose(slab.z, np.arange(0.25, 3.5, 0.5))  # [3, 3.5) holds 3.1
    with pytest.raises(ValueError, match="width"):
        XZGrid(8.0, 8, np.arange(3.0), "lucy")
    with pytest.raises(ValueError, match="kernel"):
        XZGrid(8.0, 8, np.arange(3.0), "box", 1.0)
    with pytest.raises(ValueError, match="equally spaced"):
        XZGrid(8.0, 8, np.array([0.0, 1.0, 3.0]), "lucy", 1.0)
    with pytest.raises(ValueError, match="at most"):
        XZGrid.uniform(8.0, 0.0, 100.0, 1e-3, kernel="lucy", width=1.0)
    snap = make_snapshot(cubic_lattice(1.0, 4, 4, 3, 0.5), box=(4.0, 4.0))
    with pytest.raises(ValueError, match="lx"):
        xz_moments(snap, grid)


@pytest.mark.parametrize("dimension", [2, 3])
def test_grid_x_average_is_the_depth_profile_of_the_same_kernel(dimension: int) -> None:
    """Slab cells dx x dz averaged over x are slices of dz; the 2D Gaussian (cut at 8 w)
    integrated over x is the 1D Gaussian: contact stress along the branches included."""
    snap, _ = column_at_rest(dimension, 23.0, np.random.default_rng(12))
    edges = np.arange(-0.5, 11.0, 0.37)
    pairs = [(XZGrid(8.0, 32, 0.5 * (edges[1:] + edges[:-1]), "slab"), SlabKernel(edges))]
    z = np.arange(-2.0, 13.0, 0.3)
    pairs.append((XZGrid(8.0, 40, z, "gaussian", 0.6), GaussianKernel(z, 0.6)))
    for grid, kernel in pairs:
        fields = compute_xz_fields([snap], grid)
        profiles = compute_profiles([snap], kernel=kernel)
        for name in ("mass_density", "count_density", "szz", "sxz", "sxx", "syy", "szz_contact",
                     "sxz_contact", "szz_kinetic"):
            expected = profiles.value(name)
            assert_exact(fields.x_average(name), expected,
                         scale=float(np.max(np.abs(expected))) or 1.0)


# ------------------------------------------------------------------- time-resolved fields


def test_time_resolved_fields_follow_a_changing_shear_rate() -> None:
    rates = 0.1 + 0.05 * np.arange(12)
    snaps = [sheared(g, layers=20, step=s) for s, g in enumerate(rates)]
    kernel = LucyKernel(np.arange(4.0, 17.0, 0.5), C)
    blocks = time_resolved_fields(snaps, kernel, stride=3)  # 4 frames of 3 snapshots
    assert blocks.geometry == "z" and blocks.average == 3
    np.testing.assert_allclose(blocks.frames["time"], [1.0, 4.0, 7.0, 10.0])
    np.testing.assert_array_equal(blocks.frames["step_first"], [0, 3, 6, 9])
    mean_rates = rates.reshape(4, 3).mean(axis=1)
    assert_exact(blocks.values["vx"], mean_rates[:, None] * kernel.stations[None, :])
    assert_exact(blocks.values["shear_rate"][:, 1:-1],
                 np.repeat(mean_rates[:, None], kernel.size - 2, axis=1))
    assert list(blocks.table.columns[:7]) == ["frame", "time", "time_first", "time_last",
                                              "step_first", "step_last", "n_snapshots"]
    assert len(blocks.table) == 4 * kernel.size and set(FIELD_NAMES) <= set(blocks.table)
    # Single snapshots every 5 on the x-z grid: each frame is its snapshot's field.
    grid = XZGrid.uniform(6.0, 0.0, 20.0, 0.5, kernel="lucy", width=C)
    frames = time_resolved_fields(snaps, grid, stride=5, average=1)
    inside = (grid.z - C > 0.0) & (grid.z + C < 20.0)
    assert frames.geometry == "xz" and len(frames.frames) == 3
    for f, s in enumerate((0, 5, 10)):
        vx = frames.values["vx"][f][:, inside]
        assert_exact(vx, np.broadcast_to(rates[s] * grid.z[inside], vx.shape))
    with pytest.raises(ValueError, match="average"):
        time_resolved_fields(snaps, kernel, stride=1, average=13)


def test_select_window_by_times_or_count() -> None:
    snaps = [sheared(0.1, layers=2, step=s) for s in range(10)]
    assert [s.step for s in select_window(snaps, time_first=2.0, time_last=5.0)] == [2, 3, 4, 5]
    assert [s.step for s in select_window(snaps, time_first=7.0)] == [7, 8, 9]
    assert [s.step for s in select_window(snaps, last=3)] == [7, 8, 9]
    with pytest.raises(ValueError, match="no snapshot"):
        select_window(snaps, time_first=20.0)
    with pytest.raises(ValueError, match="before"):
        select_window(snaps, time_first=5.0, time_last=2.0)
    with pytest.raises(ValueError, match="not both"):
        select_window(snaps, time_first=1.0, last=2)


# ------------------------------------------------------------------ files and the command


def pile_run(run_dir: Path, n: int = 24) -> list[Snapshot]:
    rng = np.random.default_rng(41)
    snaps = [test_bulk.layered_pile(rng, step=s) for s in range(n)]
    test_bulk.write_run(run_dir, snaps, 7.0 + 0.1 * rng.standard_normal(n))
    write_manifest(run_dir)
    return snaps


def test_write_fields_writes_csv_parquet_and_metadata(tmp_path: Path) -> None:
    snaps = pile_run(tmp_path)
    out = write_fields(tmp_path, kernel="lucy", width=2.0, grid="xz", dx=1.0,
                       window=(0.05, 0.2), stride=4)
    names = sorted(p.name for p in out.paths)
    assert names == ["fields.json", "fields_time.csv", "fields_time.parquet", "fields_xz.csv",
                     "fields_xz.parquet"]
    meta = json.loads((tmp_path / "fields.json").read_text())
    assert meta["units"]["length"] == "d" and "d = m = g = 1" in meta["units"]["system"]
    assert meta["units"]["stress"].startswith("m g/d")  # 2D: force per length
    assert meta["kernel"]["kind"] == "lucy" and meta["kernel"]["width"] == 2.0
    assert meta["kernel"]["geometry"] == "xz" and meta["kernel"]["periodic_x"] is True
    assert meta["kernel"]["nx"] == 20 and meta["kernel"]["dx"] == 1.0
    window = [s for s in snaps if 0.05 <= s.time <= 0.2]
    assert meta["window"]["requested"]["time_first"] == 0.05
    assert window[0].time <= meta["window"]["time_first"] < meta["window"]["time_last"]
    assert meta["window"]["time_last"] == pytest.approx(window[-1].time)
    assert meta["files"]["fields_time"]["stride"] == 4
    assert meta["files"]["fields_time"]["frames"] == len(window) // 4
    table = pd.read_csv(tmp_path / "fields_xz.csv")
    assert {"x", "z", "phi", "vx", "szz", "sxz", "phi_err"} <= set(table.columns)
    assert meta["files"]["fields_xz"]["columns"]["szz"] == meta["units"]["stress"]
    parquet = pd.read_parquet(tmp_path / "fields_xz.parquet")
    pd.testing.assert_frame_equal(parquet, out.averaged.table, check_exact=True)
    np.testing.assert_allclose(table["szz"], parquet["szz"], rtol=1e-9, atol=1e-12)
    stored = read_field_metadata(tmp_path / "fields_xz.parquet")
    assert stored["kernel"] == meta["kernel"] and stored["window"] == meta["window"]
    assert pq.read_schema(tmp_path / "fields_time.parquet").metadata[b"bagnold"]
    frames = pd.read_csv(tmp_path / "fields_time.csv")
    assert frames["frame"].nunique() == len(window) // 4
    # The manifest declares the field files as written later: the audit does not call
    # them additions.
    assert set(FIELD_FILES) <= set(WRITTEN_LATER)
    verification = verify_manifest(tmp_path)
    assert verification.ok, verification.messages()
    assert set(names) <= set(verification.written_later)
    # A second call replaces them; what it does not write (the grid, the frames) goes.
    again = write_fields(tmp_path, kernel="gaussian", last=5)
    assert sorted(p.name for p in again.paths) == ["fields.json", "fields_z.csv",
                                                   "fields_z.parquet"]
    assert not (tmp_path / "fields_xz.csv").exists()
    assert not (tmp_path / "fields_time.parquet").exists()
    depth = pd.read_csv(tmp_path / "fields_z.csv")
    assert {"z", *FIELD_NAMES, "phi_err"} <= set(depth.columns)
    meta = json.loads((tmp_path / "fields.json").read_text())
    assert meta["kernel"]["kind"] == "gaussian" and meta["kernel"]["width"] == 0.5
    assert meta["window"]["time_last"] == pytest.approx(snaps[-1].time)


def test_analyze_run_dir_with_the_lucy_kernel(tmp_path: Path) -> None:
    pile_run(tmp_path)
    result = analyze_run_dir(tmp_path, kernel="lucy", width=1.5, write=False)
    assert result.profiles.options["kind"] == "lucy" and result.profiles.options["width"] == 1.5
    assert isinstance(result.profiles.kernel, LucyKernel)
    assert result.bulk.eq10.holds  # the exact balance of the pile, through the Lucy kernel
    assert result.bulk.phi.value == pytest.approx(test_bulk.BULK_PHI, abs=5e-3)
    slab = analyze_run_dir(tmp_path, kernel="slab", width=0.5, write=False)
    np.testing.assert_allclose(np.diff(slab.profiles.kernel.edges), 0.5)
    assert isinstance(make_kernel("lucy", 0.0, 5.0), LucyKernel)
    with pytest.raises(ValueError, match="kernel"):
        make_kernel("box", 0.0, 5.0)


def test_cli_analyze_coarse_graining_flags(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    pile_run(tmp_path)
    assert main(["analyze", str(tmp_path), "--bin-width", "1.0"]) == 0
    assert not any((tmp_path / name).exists() for name in FIELD_FILES)  # only when asked
    capsys.readouterr()
    assert main(["analyze", str(tmp_path), "--kernel", "lucy", "--width", "2", "--grid", "xz",
                 "--dx", "1", "--stride", "4", "--window", "0.05", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "fields (xz, lucy kernel, width 2.0 d" in out and "fields_time.parquet" in out
    bulk = json.loads((tmp_path / "bulk.json").read_text())
    assert bulk["coarse_graining"]["kind"] == "lucy"
    meta = json.loads((tmp_path / "fields.json").read_text())
    assert meta["grid"] == "xz" and meta["kernel"]["dx"] == 1.0
    assert main(["analyze", str(tmp_path), "--kernel", "gaussian", "--last", "6",
                 "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["fields"]["window"]["requested"]["last"] == 6
    assert record["fields"]["kernel"]["kind"] == "gaussian"
    assert (tmp_path / "fields_z.csv").exists() and not (tmp_path / "fields_xz.csv").exists()
    for argv, message in ((["--window", "0.2", "0.1"], "--window"),
                          (["--dx", "1"], "--dx"), (["--width", "-1"], "--width"),
                          (["--stride", "0"], "--stride"),
                          (["--window", "0", "1", "--last", "3"], "--last"),
                          (["--window", "5", "6"], "no snapshot")):
        assert main(["analyze", str(tmp_path), *argv]) == 2
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["analyze", str(tmp_path), "--kernel", "box"])


def test_field_files_are_declared_written_later_and_cleared_by_a_fresh_run() -> None:
    from bagnold.analysis.coarse_grain import FIELD_FILES
    from bagnold.manifest import WRITTEN_LATER
    from bagnold.rundir import ANALYSIS_FILES, RUN_FILES

    assert set(FIELD_FILES) <= set(WRITTEN_LATER)
    assert set(FIELD_FILES) <= set(ANALYSIS_FILES) <= set(RUN_FILES)
