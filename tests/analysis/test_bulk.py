"""Bulk region, bulk numbers and ``analyze_run_dir`` on a synthetic pile with a known answer.

The pile (2D, ``Lx = 20``): layers of unit disks at ``z = k + 1/2`` filling slices ``[k, k+1)``
exactly, ``n_k`` disks per layer -- a bottom boundary layer, a bulk of 18 per layer
(``phi = 18 pi / 80``) and a dilatant surface. Every mobile disk rests on one disk of the layer
below, each contact carrying the weight of everything it supports, so every disk is in exact
force balance. The weight above slice ``k`` is then ``18 (17.5 - z)`` in the bulk: Eq 10 with
``rho m = 0.9`` and ``z_top = 17.5`` exactly. Velocities follow Bagnold's profile
``v = 10 - a (17.5 - z)^{3/2}`` plus zero-mean noise.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bagnold.analysis.bulk import analyze_profiles, analyze_run_dir, find_bulk_region
from bagnold.analysis.profiles import SlabKernel, compute_profiles
from bagnold.analysis.statistics import critical_value
from bagnold.rundir import SeriesWriter, Snapshot, write_snapshot

LX = 20.0
LAYERS = [12, 14, 16] + [18] * 12 + [16, 13, 9, 5, 2]
BULK_PHI = 18 * math.pi / 80.0
Z_TOP, MASS_DENSITY, AMPLITUDE, SURFACE_VELOCITY = 17.5, 0.9, 0.1, 10.0
TILT = 22.0
EXACT = 1e-12
REQUIRED_COLUMNS = ("z", "phi", "rho", "vx", "vy", "vz", "sxx", "syy", "szz", "sxy", "sxz",
                    "syz")


def layered_pile(rng: np.random.Generator, step: int = 0, velocity_noise: float = 0.05,
                 force_noise: float = 0.0) -> Snapshot:
    theta = math.radians(TILT)
    gravity = np.array([math.sin(theta), 0.0, -math.cos(theta)])
    positions = [[(i + 0.5) * LX / 20, 0.0, -0.5] for i in range(20)]  # fixed bottom row
    layer_of = [-1] * 20
    for k, count in enumerate(LAYERS):
        shift = rng.uniform(0.0, LX / count)
        positions += [[(shift + i * LX / count) % LX, 0.0, k + 0.5] for i in range(count)]
        layer_of += [k] * count
    positions = np.array(positions)
    layer_of = np.array(layer_of)
    n = len(positions)
    parent = np.full(n, -1)
    for i in range(20, n):
        below = np.nonzero(layer_of == layer_of[i] - 1)[0]
        dx = (positions[below, 0] - positions[i, 0] + 0.5 * LX) % LX - 0.5 * LX
        parent[i] = below[np.argmin(np.abs(dx))]
    load = np.where(layer_of >= 0, 1.0, 0.0)
    for i in sorted(range(20, n), key=lambda j: -layer_of[j]):
        load[parent[i]] += load[i] if layer_of[parent[i]] >= 0 else 0.0
    ci = np.arange(20, n)
    cj = parent[20:]
    scale = 1.0 + force_noise * rng.standard_normal(ci.size)
    force = -(load[ci] * scale)[:, None] * gravity[None, :]
    branch = positions[ci] - positions[cj]
    branch[:, 0] = (branch[:, 0] + 0.5 * LX) % LX - 0.5 * LX  # minimum image
    z = positions[:, 2]
    vx = SURFACE_VELOCITY - AMPLITUDE * np.clip(Z_TOP - z, 0.0, None) ** 1.5
    vx = vx + velocity_noise * rng.standard_normal(n)
    velocities = np.column_stack([vx, np.zeros(n), np.zeros(n)])
    fixed = layer_of < 0
    velocities[fixed] = 0.0
    return Snapshot(
        step=step, time=0.01 * step, dimension=2, box=(LX, 0.0), tilt_deg=TILT, gravity=1.0,
        ids=np.arange(n), positions=positions, velocities=velocities,
        angular_velocities=np.zeros((n, 3)), diameters=np.ones(n), masses=np.ones(n),
        fixed=fixed, contact_i=ci, contact_j=cj, contact_force=force, contact_branch=branch,
    )


def pile_profiles(snapshots: int = 24, **kwargs) -> object:
    rng = np.random.default_rng(31)
    snaps = [layered_pile(rng, step=s, **kwargs) for s in range(snapshots)]
    return compute_profiles(snaps, kernel=SlabKernel(np.arange(-1.0, 21.0)), block_length=1)


def test_bulk_region_is_the_slices_of_constant_phi() -> None:
    profiles = pile_profiles()
    region = find_bulk_region(profiles)
    assert region.found, region.reason
    assert (region.z_low, region.z_high) == (3.0, 15.0)
    assert region.phi_reference == pytest.approx(BULK_PHI, rel=EXACT)
    assert region.bottom_z == 0.0
    # phi falls to half its bulk value in the layer of 9 disks (z = 17.5).
    assert region.surface_z == pytest.approx(17.5, rel=EXACT)
    assert region.bottom_layer_thickness == 3.0 and region.surface_layer_thickness == 2.5
    deeper = find_bulk_region(profiles, min_surface_depth=6.0)
    assert deeper.z_high == 11.0
    assert not find_bulk_region(profiles, min_thickness=13.0).found


def test_sloping_packing_fraction_has_no_bulk() -> None:
    rng = np.random.default_rng(32)
    positions, count = [], 18
    for k in range(20):
        count_k = max(2, count - k // 2)
        positions += [[(i + 0.5) * LX / count_k, 0.0, k + 0.5] for i in range(count_k)]
    n = len(positions)
    snap = Snapshot(step=0, time=0.0, dimension=2, box=(LX, 0.0), tilt_deg=TILT, gravity=1.0,
                    ids=np.arange(n), positions=np.array(positions),
                    velocities=rng.normal(size=(n, 3)), angular_velocities=np.zeros((n, 3)),
                    diameters=np.ones(n), masses=np.ones(n), fixed=np.zeros(n, bool))
    region = find_bulk_region(compute_profiles([snap], kernel=SlabKernel(np.arange(-1.0, 21))))
    assert not region.found and "need min_thickness" in region.reason


def test_bulk_numbers_of_the_synthetic_pile() -> None:
    profiles = pile_profiles(velocity_noise=0.05)
    bulk = analyze_profiles(profiles)
    theta = math.radians(TILT)
    assert bulk.phi.value == pytest.approx(BULK_PHI, rel=EXACT)
    assert bulk.mass_density.value == pytest.approx(MASS_DENSITY, rel=EXACT)
    # Every contact force is parallel to gravity: -sigma_xz / sigma_zz = tan(theta) exactly.
    assert bulk.stress_ratio.value == pytest.approx(math.tan(theta), rel=EXACT)
    assert bulk.transverse_stress_deficit is None  # 2D
    surface = bulk.effective_surface
    # Eq 10 holds exactly (noise-free forces): curve_fit's xtol 1.49e-8 bounds the deviation.
    assert surface.z_top.value == pytest.approx(Z_TOP, rel=1e-7)
    assert surface.mass_density.value == pytest.approx(MASS_DENSITY, rel=1e-7)
    # Bagnold: tau = rho g sin(theta) (z_top - z) and dv/dz = 1.5 a (z_top - z)^{1/2}, so
    # A = rho g sin(theta) / (2.25 a^2) with no offset. The shear rate comes from central
    # differences of v, whose relative error on (z_top - z)^{3/2} is 1/(24 u^2), u >= 2.5 in
    # the bulk; the noise on v adds its own error: the fit must agree within both.
    coefficient = MASS_DENSITY * math.sin(theta) / (2.25 * AMPLITUDE**2)
    truncation = 2.0 / (24.0 * 2.5**2)
    fit = bulk.bagnold_without_offset
    allowed = truncation * coefficient + critical_value(0.999, fit.coefficient.dof) * (
        fit.coefficient.error)
    assert abs(fit.coefficient.value - coefficient) <= allowed
    velocity = bulk.bagnold_velocity
    assert velocity.amplitude.covers(AMPLITUDE, 0.999)
    assert velocity.surface_velocity.covers(SURFACE_VELOCITY, 0.999)


def test_force_balance_checks_hold_on_noisy_unbiased_forces_and_fail_on_biased_ones() -> None:
    profiles = pile_profiles(snapshots=40, force_noise=0.2)
    bulk = analyze_profiles(profiles)
    assert bulk.eq10.holds, bulk.eq10.reason
    assert bulk.eq11.holds, bulk.eq11.reason
    assert bulk.eq10.n_slices >= 17
    # Forces 10 % too strong break Eq 10 (the weight above is unchanged).
    rng = np.random.default_rng(33)
    snaps = []
    for s in range(40):
        snap = layered_pile(rng, step=s, force_noise=0.2)
        snaps.append(Snapshot(**{**snap.__dict__, "contact_force": 1.1 * snap.contact_force}))
    biased = analyze_profiles(compute_profiles(snaps, kernel=SlabKernel(np.arange(-1.0, 21.0))))
    assert not biased.eq10.holds
    assert biased.eq11.holds  # the ratio sigma_xz / sigma_zz is untouched


def write_run(run_dir: Path, snapshots: list[Snapshot], velocity: np.ndarray) -> None:
    for snap in snapshots:
        write_snapshot(run_dir, snap)
    writer = SeriesWriter(run_dir)
    for snap, v in zip(snapshots, velocity, strict=True):
        writer.write({"step": snap.step, "time": snap.time, "kinetic_energy": 0.5 * 300 * v * v,
                      "rotational_energy": 0.0, "mean_vx": v, "mean_vz": 0.0,
                      "max_overlap": 0.0, "contacts": snap.contact_count})
    writer.close()


def test_analyze_run_dir_writes_profiles_and_bulk(tmp_path: Path) -> None:
    rng = np.random.default_rng(34)
    # 128 uncorrelated snapshots: a steady verdict needs 64 effectively independent samples
    # (8 blocks of 8 statistical inefficiencies, for adequate errors), from any plateau start
    # in the first quarter
    n = 128
    snaps = [layered_pile(rng, step=s, force_noise=0.1) for s in range(n)]
    write_run(tmp_path, snaps, 7.0 + 0.1 * rng.standard_normal(n))
    result = analyze_run_dir(tmp_path)
    assert result.steady_state.reached, result.steady_state.reason
    assert result.profiles.errors_adequate
    assert [a.column for a in result.steady_state.assessments][-1] == "phi"
    table = pd.read_csv(tmp_path / "profiles.csv")
    for name in REQUIRED_COLUMNS[1:]:
        assert name in table.columns and f"{name}_err" in table.columns
    np.testing.assert_allclose(table["z"], np.arange(-0.5, 20.0), rtol=EXACT)
    payload = json.loads((tmp_path / "bulk.json").read_text())
    assert payload["steady_state"]["regime"] == "steady"
    assert payload["bulk"]["phi"]["value"] == pytest.approx(BULK_PHI, rel=EXACT)
    assert payload["bulk"]["eq10"]["holds"] is True
    assert payload["bulk"]["stress_ratios"]["tan_theta"] == pytest.approx(
        math.tan(math.radians(TILT)), rel=EXACT)
    for key in ("with_offset", "without_offset", "velocity_profile"):
        assert payload["bulk"]["bagnold"][key] is not None
    assert payload["bulk"]["effective_surface"]["z_top"]["value"] == pytest.approx(
        Z_TOP, abs=critical_value(0.999, result.profiles.n_blocks - 1)
        * result.bulk.effective_surface.z_top.error)
    gaussian = analyze_run_dir(tmp_path, kernel="gaussian", gaussian_width=0.5, write=False)
    assert gaussian.bulk.eq10.holds and gaussian.profiles.options["kind"] == "gaussian"


def test_analyze_run_dir_flags_a_run_without_plateau(tmp_path: Path) -> None:
    rng = np.random.default_rng(35)
    snaps = [layered_pile(rng, step=s) for s in range(40)]
    write_run(tmp_path, snaps, 0.2 * np.arange(40.0))  # still accelerating
    result = analyze_run_dir(tmp_path)
    assert not result.steady_state.reached
    assert any("not in steady state" in w for w in result.warnings)
    payload = json.loads((tmp_path / "bulk.json").read_text())
    assert payload["steady_state"]["reached"] is False
    assert payload["window"]["n_snapshots"] == 20  # the last half
    with pytest.raises(ValueError, match="steady state"):
        analyze_run_dir(tmp_path, require_steady=True, write=False)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"bin_width": -1.0}, "bin_width"), ({"kernel": "box"}, "kernel"),
     ({"kernel": "gaussian", "gaussian_width": 0.0}, "gaussian_width")],
)
def test_analyze_run_dir_bad_input(tmp_path: Path, kwargs: dict, name: str) -> None:
    rng = np.random.default_rng(36)
    write_run(tmp_path, [layered_pile(rng, step=s) for s in range(10)], np.ones(10))
    with pytest.raises(ValueError, match=name):
        analyze_run_dir(tmp_path, write=False, **kwargs)
    with pytest.raises(ValueError, match="run_dir"):
        analyze_run_dir(tmp_path / "empty")


def test_public_api() -> None:
    import bagnold.analysis as analysis

    # a namespace package (no __init__.py picked up) would hide the public API
    assert getattr(analysis, "__file__", None) is not None, "reinstall: pip install -e ."
    for name in ("analyze_run_dir", "compute_profiles", "check_eq10", "check_eq11",
                 "detect_steady_state", "fit_bagnold_stress", "Estimate", "FIELD_NAMES"):
        assert hasattr(analysis, name)
    assert set(analysis.__all__) <= set(dir(analysis))


def test_normal_stress_anomaly_and_syy_deficit_in_3d() -> None:
    # Cubic lattice (spacing 1, 4 x 4 per layer) with velocity fluctuations s_a u_a whose sign
    # patterns (-1)^i, (-1)^j, (-1)^(i+j) have zero mean and zero cross products in every
    # layer: the stress is diagonal, sigma_aa = rho u_a^2 with rho = 1.
    u = np.array([0.30, 0.25, 0.28])
    i, j, k = np.meshgrid(np.arange(4), np.arange(4), np.arange(20), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    positions = np.column_stack([i + 0.5, j + 0.5, k + 0.5])
    signs = np.column_stack([(-1.0) ** i, (-1.0) ** j, (-1.0) ** (i + j)])
    n = positions.shape[0]
    snap = Snapshot(step=0, time=0.0, dimension=3, box=(4.0, 4.0), tilt_deg=TILT, gravity=1.0,
                    ids=np.arange(n), positions=positions, velocities=signs * u,
                    angular_velocities=np.zeros((n, 3)), diameters=np.ones(n),
                    masses=np.ones(n), fixed=np.zeros(n, bool))
    bulk = analyze_profiles(compute_profiles([snap], kernel=SlabKernel(np.arange(0.0, 21.0))))
    assert bulk.region.found and bulk.phi.value == pytest.approx(math.pi / 6.0, rel=EXACT)
    sxx, syy, szz = u**2
    assert bulk.normal_stress_anomaly.value == pytest.approx((sxx - szz) / szz, rel=EXACT)
    assert bulk.transverse_stress_deficit.value == pytest.approx(
        1.0 - 2.0 * syy / (sxx + szz), rel=EXACT)
    assert bulk.temperature.value == pytest.approx(float(np.sum(u**2)) / 3.0, rel=EXACT)
    row = bulk.to_row()
    assert row["syy_deficit"] == bulk.transverse_stress_deficit.value
    assert math.isnan(row["syy_deficit_err"])  # one snapshot: no error bar, said so
