"""Depth profiles on synthetic snapshots whose fields are known exactly.

Exact-geometry and exact-balance identities are compared to 1e-12 relative: every quantity is
a sum of O(10^3) rounded terms, so rounding stays orders of magnitude below that. Gaussian
coarse graining of a lattice of period ``a`` differs from the continuum value by the Poisson
sum ``~ exp(-2 pi^2 w^2 / a^2)``, below 1e-19 for ``w = 1.5 a``; stations closer than ``8 w``
to the ends of the lattice (``Phi(-8) ~ 6e-16``) are left out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, special

from bagnold.analysis.profiles import (
    FIELD_NAMES,
    GaussianKernel,
    SlabKernel,
    compute_profiles,
    disk_area_below,
    particle_volume,
    snapshot_moments,
    sphere_volume_below,
)
from bagnold.analysis.statistics import block_means
from bagnold.rundir import Snapshot

EXACT = 1e-12
REQUIRED_COLUMNS = ("z", "phi", "rho", "vx", "vy", "vz", "sxx", "syy", "szz", "sxy", "sxz",
                    "syz")


def assert_exact(actual, expected, scale: float | None = None) -> None:
    """Agreement to rounding: ``|actual - expected| <= 1e-12 * scale`` (default: max |expected|)."""
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    scale = float(np.max(np.abs(expected))) if scale is None else scale
    deviation = float(np.max(np.abs(actual - expected))) if actual.size else 0.0
    assert actual.shape == expected.shape, f"shapes differ: {actual.shape} vs {expected.shape}"
    assert deviation <= EXACT * max(scale, np.finfo(float).tiny), (
        f"max deviation {deviation:.3e} exceeds {EXACT:g} x scale {scale:.3e}"
    )


def test_assert_exact_can_fail() -> None:
    with pytest.raises(AssertionError, match="exceeds"):
        assert_exact([1.0, 2.0], [1.0, 2.0 * (1.0 + 1e-10)])
    with pytest.raises(AssertionError, match="shapes"):
        assert_exact([1.0], [1.0, 1.0])
    assert_exact([1.0, 2.0], [1.0, 2.0 * (1.0 + 1e-14)])


def make_snapshot(
    positions: np.ndarray,
    *,
    dimension: int = 3,
    box: tuple[float, float] = (6.0, 6.0),
    tilt_deg: float = 0.0,
    velocities: np.ndarray | None = None,
    diameters: np.ndarray | None = None,
    masses: np.ndarray | None = None,
    fixed: np.ndarray | None = None,
    contacts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    step: int = 0,
) -> Snapshot:
    positions = np.asarray(positions, dtype=float)
    n = positions.shape[0]
    ci, cj, force, branch = contacts if contacts is not None else (
        np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros((0, 3)),
        np.zeros((0, 3)),
    )
    return Snapshot(
        step=step, time=float(step), dimension=dimension, box=box, tilt_deg=tilt_deg,
        gravity=1.0, ids=np.arange(n), positions=positions,
        velocities=np.zeros((n, 3)) if velocities is None else np.asarray(velocities, float),
        angular_velocities=np.zeros((n, 3)),
        diameters=np.ones(n) if diameters is None else np.asarray(diameters, float),
        masses=np.ones(n) if masses is None else np.asarray(masses, float),
        fixed=np.zeros(n, bool) if fixed is None else np.asarray(fixed, bool),
        contact_i=np.asarray(ci, dtype=np.int64), contact_j=np.asarray(cj, dtype=np.int64),
        contact_force=np.asarray(force, float), contact_branch=np.asarray(branch, float),
    )


def cubic_lattice(spacing: float, nx: int, ny: int, nz: int, z0: float) -> np.ndarray:
    x, y, z = np.meshgrid(spacing * (np.arange(nx) + 0.5), spacing * (np.arange(ny) + 0.5),
                          z0 + spacing * np.arange(nz), indexing="ij")
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()])


def triangular_lattice_2d(spacing: float, nx: int, nz: int, z0: float) -> np.ndarray:
    height = spacing * math.sqrt(3.0) / 2.0
    rows = []
    for k in range(nz):
        x = spacing * (np.arange(nx) + 0.5 * (k % 2))
        rows.append(np.column_stack([x, np.zeros(nx), np.full(nx, z0 + k * height)]))
    return np.vstack(rows)


# ---------------------------------------------------------------------------- exact geometry


@pytest.mark.parametrize("plane", [-0.7, -0.5, -0.31, 0.0, 0.12, 0.49, 0.5, 0.9])
def test_cap_and_segment_formulas_against_quadrature(plane: float) -> None:
    radius, centre = 0.5, 0.0
    top = min(max(plane, -radius), radius)
    sphere = integrate.quad(lambda s: math.pi * (radius**2 - s**2), -radius, top,
                            epsabs=1e-15, epsrel=1e-13)[0]
    # s = R sin(t) makes the disk's chord length 2 R cos(t) ds = 2 R^2 cos(t)^2 dt smooth.
    disk = integrate.quad(lambda t: 2.0 * radius**2 * math.cos(t) ** 2, -0.5 * math.pi,
                          math.asin(top / radius), epsabs=1e-15, epsrel=1e-13)[0]
    assert_exact(sphere_volume_below(plane, centre, radius), sphere,
                 scale=4.0 * math.pi * radius**3 / 3.0)
    assert_exact(disk_area_below(plane, centre, radius), disk, scale=math.pi * radius**2)


@pytest.mark.parametrize("dimension", [2, 3])
def test_slab_volumes_add_up_to_the_particle_volumes(dimension: int) -> None:
    rng = np.random.default_rng(11)
    n = 200
    positions = rng.uniform(0.0, 6.0, size=(n, 3))
    positions[:, 2] = rng.uniform(1.0, 9.0, size=n)
    if dimension == 2:
        positions[:, 1] = 0.0
    diameters = rng.uniform(0.6, 1.4, size=n)
    snap = make_snapshot(positions, dimension=dimension, diameters=diameters)
    edges = np.sort(np.concatenate([[-1.0, 11.0], rng.uniform(-1.0, 11.0, size=30)]))
    kernel = SlabKernel(edges)
    moments = snapshot_moments(snap, kernel)
    area = 36.0 if dimension == 3 else 6.0
    total_volume = np.sum(moments["volume"] * kernel.widths) * area
    assert_exact(total_volume, np.sum(particle_volume(0.5 * diameters, dimension)))
    # rho counts each particle by its volume fraction: the counts add up to N.
    assert_exact(np.sum(moments["number_volume"] * kernel.widths) * area, n)


def test_cubic_lattice_has_its_packing_fraction_in_every_interior_slab() -> None:
    a = 1.1
    positions = cubic_lattice(a, 5, 5, 12, z0=2.0)
    snap = make_snapshot(positions, box=(5 * a, 5 * a))
    exact_phi = math.pi / (6.0 * a**3)
    for offset in (0.0, 0.123, 0.5 * a):
        kernel = SlabKernel(2.0 + offset + a * np.arange(-2, 14))
        profiles = compute_profiles([snap], kernel=kernel)
        interior = (kernel.edges[:-1] >= 2.0 + 0.5) & (kernel.edges[1:] <= 2.0 + 11 * a - 0.5)
        assert interior.sum() >= 8
        assert_exact(profiles.value("phi")[interior], np.full(interior.sum(), exact_phi))
        assert_exact(profiles.value("rho")[interior], np.full(interior.sum(), 1.0 / a**3))


def test_triangular_lattice_2d_packing_fraction() -> None:
    positions = triangular_lattice_2d(1.0, 12, 14, z0=1.0)
    snap = make_snapshot(positions, dimension=2, box=(12.0, 0.0))
    height = math.sqrt(3.0) / 2.0
    kernel = SlabKernel(1.0 + 0.3 + height * np.arange(-2, 17))
    profiles = compute_profiles([snap], kernel=kernel)
    interior = (kernel.edges[:-1] >= 1.0 + 0.5) & (kernel.edges[1:] <= 1.0 + 13 * height - 0.5)
    exact_phi = math.pi / (2.0 * math.sqrt(3.0))  # ~0.9069, the paper's 2D crystal
    assert interior.sum() >= 8
    assert_exact(profiles.value("phi")[interior], np.full(interior.sum(), exact_phi))
    assert_exact(profiles.value("phi")[interior],
                 math.pi / 4.0 * profiles.value("rho")[interior])  # phi_2D = pi rho d^2 / 4


@pytest.mark.parametrize(("dimension", "spacing"), [(3, 1.0), (2, 1.2)])
def test_gaussian_coarse_graining_of_a_lattice(dimension: int, spacing: float) -> None:
    layers = 40
    if dimension == 3:
        positions = cubic_lattice(spacing, 4, 4, layers, z0=0.0)
        box = (4 * spacing, 4 * spacing)
        exact_phi = math.pi / (6.0 * spacing**3)
        area = box[0] * box[1]
    else:
        x = spacing * (np.arange(10) + 0.5)
        positions = np.array([[xi, 0.0, k * spacing] for k in range(layers) for xi in x])
        box = (10 * spacing, 0.0)
        exact_phi = math.pi / (4.0 * spacing**2)
        area = box[0]
    width = 1.5 * spacing
    snap = make_snapshot(positions, dimension=dimension, box=box)
    kernel = GaussianKernel.uniform(-12 * width, (layers - 1) * spacing + 12 * width, width,
                                    spacing=0.1 * width)
    profiles = compute_profiles([snap], kernel=kernel)
    z = kernel.stations
    interior = (z > 8 * width + 0.5) & (z < (layers - 1) * spacing - 8 * width - 0.5)
    assert interior.sum() > 10
    assert_exact(profiles.value("phi")[interior], np.full(interior.sum(), exact_phi))
    # Sum rule: the integral of phi over z is the particles' total volume per area.
    total = np.trapezoid(profiles.value("phi"), z) * area
    assert_exact(total, positions.shape[0] * particle_volume(0.5, dimension))


# ------------------------------------------------------------------------------- velocities


def sheared_lattice(gamma: float, u: float, uz: float, layers: int = 20) -> Snapshot:
    """Cubic lattice (spacing 1, layers at z = k + 1/2) with v_x = gamma z + s u, v_z = s uz,
    s = +-1 a checkerboard in x with zero mean in every layer."""
    positions = cubic_lattice(1.0, 6, 4, layers, z0=0.5)
    sign = np.where(np.floor(positions[:, 0]).astype(int) % 2 == 0, 1.0, -1.0)
    velocities = np.column_stack([gamma * positions[:, 2] + sign * u, np.zeros(len(sign)),
                                  sign * uz])
    return make_snapshot(positions, box=(6.0, 4.0), velocities=velocities)


def test_linear_shear_field_gives_exact_velocity_shear_rate_and_kinetic_stress() -> None:
    gamma, u, uz = 0.37, 0.2, 0.1
    snap = sheared_lattice(gamma, u, uz)
    profiles = compute_profiles([snap], kernel=SlabKernel(np.arange(0.0, 21.0)))
    z = profiles.z
    interior = slice(1, 19)
    per_area = 1.0 / 1.0  # 24 particles per layer of 24 area, per unit height
    assert_exact(profiles.value("vx"), gamma * z)
    assert_exact(profiles.value("shear_rate")[interior], np.full(18, gamma))
    assert_exact(profiles.value("vz"), np.zeros_like(z), scale=uz)
    # Kinetic stresses are differences of second moments ~ (gamma z)^2: rounding scales so.
    second_moment = per_area * (gamma * z.max()) ** 2
    assert_exact(profiles.value("sxx_kinetic"), np.full(20, per_area * u * u), second_moment)
    assert_exact(profiles.value("szz_kinetic"), np.full(20, per_area * uz * uz), second_moment)
    assert_exact(profiles.value("sxz_kinetic"), np.full(20, per_area * u * uz), second_moment)
    assert_exact(profiles.value("temperature"), np.full(20, (u * u + uz * uz) / 3.0),
                 second_moment)
    assert_exact(profiles.value("count_density"), np.full(20, per_area))


def test_gaussian_coarse_graining_of_a_linear_shear_field() -> None:
    gamma, u, uz = 0.37, 0.2, 0.0
    snap = sheared_lattice(gamma, u, uz, layers=40)
    width = 1.5
    kernel = GaussianKernel(np.linspace(0.5 + 8 * width, 39.5 - 8 * width, 5), width)
    profiles = compute_profiles([snap], kernel=kernel)
    assert_exact(profiles.value("vx"), gamma * kernel.stations)
    assert_exact(profiles.value("shear_rate"), np.full(5, gamma))
    # Fluctuations about the coarse-grained mean include the mean shear across the kernel:
    # sum m (gamma (z_i - z))^2 psi(z - z_i) = rho gamma^2 w^2 (Poisson-exact here). It is
    # the difference of second moments ~ (gamma z)^2, so rounding scales with those.
    second_moment = (gamma * kernel.stations.max()) ** 2
    assert_exact(profiles.value("sxx_kinetic"), np.full(5, u * u + gamma**2 * width**2),
                 scale=second_moment)


# ---------------------------------------------------------------------------- contact stress


def column_at_rest(dimension: int, tilt_deg: float, rng: np.random.Generator
                   ) -> tuple[Snapshot, float]:
    """Columns of particles resting on fixed bottom particles, each contact carrying the weight
    of everything above it (force balance of every particle holds exactly); branch vectors
    tilted at random, and horizontal contacts between neighbours that carry no weight."""
    theta = math.radians(tilt_deg)
    gravity = np.array([math.sin(theta), 0.0, -math.cos(theta)])
    columns, height = 4, 9
    lx, ly = 8.0, 3.0
    positions, fixed, masses, ci, cj, force, branch = [], [], [], [], [], [], []
    for c in range(columns):
        x0 = 2.0 * c + 0.5
        y0 = 1.5 if dimension == 3 else 0.0
        base = len(positions)
        positions.append([x0, y0, 0.5])
        fixed.append(True)
        masses.append(1.0)
        z = 0.5
        column_masses = rng.uniform(0.5, 2.0, size=height)
        for k in range(height):
            b = np.array([rng.uniform(-0.3, 0.3),
                          rng.uniform(-0.3, 0.3) if dimension == 3 else 0.0,
                          rng.uniform(0.6, 1.0)])
            previous = positions[-1]
            positions.append([previous[0] + b[0], previous[1] + b[1], previous[2] + b[2]])
            fixed.append(False)
            masses.append(column_masses[k])
            above = column_masses[k:].sum()
            ci.append(base + k + 1)
            cj.append(base + k)
            force.append(-gravity * above)  # on the upper particle, by the one below
            branch.append(b)
            z = positions[-1][2]
        assert z > 0
    # A fixed-fixed contact with an arbitrary force: excluded by default.
    ci.append(0)
    cj.append(height + 1)
    force.append([5.0, 0.0, 7.0])
    branch.append(np.array(positions[0]) - np.array(positions[height + 1]))
    positions = np.array(positions)
    snap = make_snapshot(
        positions, dimension=dimension, box=(lx, ly), tilt_deg=tilt_deg,
        masses=np.array(masses), fixed=np.array(fixed),
        contacts=(np.array(ci), np.array(cj), np.array(force), np.array(branch)),
    )
    area = lx * ly if dimension == 3 else lx
    return snap, area


@pytest.mark.parametrize("dimension", [2, 3])
@pytest.mark.parametrize("kernel_kind", ["slab", "gaussian"])
def test_column_at_rest_contact_stress_equals_the_weight_above(dimension: int,
                                                               kernel_kind: str) -> None:
    tilt = 23.0
    theta = math.radians(tilt)
    snap, area = column_at_rest(dimension, tilt, np.random.default_rng(12))
    mobile = ~snap.fixed
    z_mobile = snap.positions[mobile, 2]
    m_mobile = snap.masses[mobile]
    if kernel_kind == "slab":
        kernel = SlabKernel(np.arange(-0.5, 11.0, 0.37))
        low, width = kernel.edges[:-1, None], np.diff(kernel.edges)[:, None]
        above = np.clip((z_mobile[None, :] - low) / width, 0.0, 1.0) @ m_mobile / area
        tested = kernel.edges[:-1] >= 0.5
    else:
        kernel = GaussianKernel.uniform(-1.0, 12.0, 0.3, spacing=0.1)
        above = special.ndtr((z_mobile[None, :] - kernel.stations[:, None]) / 0.3) @ m_mobile
        above = above / area
        tested = kernel.stations >= 0.5 + 8 * 0.3
    profiles = compute_profiles([snap], kernel=kernel)
    np.testing.assert_array_equal(profiles.balance_region(), tested)
    scale = math.cos(theta) * above.max()
    assert_exact(profiles.value("szz")[tested], math.cos(theta) * above[tested], scale)
    assert_exact(profiles.value("sxz")[tested], -math.sin(theta) * above[tested], scale)
    assert_exact(profiles.value("szz_weight"), math.cos(theta) * above, scale)
    assert_exact(profiles.value("syz")[tested], np.zeros(tested.sum()), scale)
    # Compressive positive: a pile at rest has sigma_zz > 0; on a slope down +x the layer above
    # pushes the one below forward, sigma_xz < 0 (Eq 11 gives its magnitude).
    assert np.all(profiles.value("szz")[tested & (above > 0)] > 0)
    assert np.all(profiles.value("sxz")[tested & (above > 0)] < 0)


def test_fixed_fixed_contacts_are_excluded_unless_asked_for() -> None:
    snap, _ = column_at_rest(2, 10.0, np.random.default_rng(13))
    kernel = SlabKernel(np.arange(-0.5, 11.0, 0.5))
    default = compute_profiles([snap], kernel=kernel)
    including = compute_profiles([snap], kernel=kernel, include_fixed_fixed_contacts=True)
    # The fixed-fixed contact is horizontal, so it would show in sigma_xx only.
    assert not np.allclose(default.value("sxx"), including.value("sxx"))
    assert_exact(default.value("szz")[default.balance_region()],
                 default.value("szz_weight")[default.balance_region()])


def test_horizontal_contact_contributes_to_sigma_xx_of_its_slab_only() -> None:
    positions = np.array([[1.0, 1.0, 2.3], [2.0, 1.0, 2.3]])
    push = 3.0
    snap = make_snapshot(
        positions, box=(4.0, 2.0),
        contacts=(np.array([1]), np.array([0]), np.array([[push, 0.0, 0.0]]),
                  np.array([[1.0, 0.0, 0.0]])),
    )
    kernel = SlabKernel(np.arange(0.0, 5.0, 0.5))
    profiles = compute_profiles([snap], kernel=kernel)
    expected = np.zeros(kernel.size)
    expected[4] = push * 1.0 / (8.0 * 0.5)  # f_x b_x / (A dz), A = 4 x 2
    assert_exact(profiles.value("sxx"), expected)
    assert_exact(profiles.value("szz"), np.zeros(kernel.size), scale=push)


def test_fixed_particles_are_left_out_of_phi_unless_asked_for() -> None:
    snap, area = column_at_rest(3, 0.0, np.random.default_rng(14))
    kernel = SlabKernel(np.arange(-1.0, 12.0, 0.5))
    volume = particle_volume(0.5, 3)
    for include, count in ((False, int((~snap.fixed).sum())), (True, snap.particle_count)):
        profiles = compute_profiles([snap], kernel=kernel, include_fixed_in_phi=include)
        assert_exact(np.sum(profiles.value("phi") * kernel.widths) * area, count * volume)
    mass = np.sum(compute_profiles([snap], kernel=kernel).value("mass_density")
                  * kernel.widths) * area
    assert_exact(mass, snap.masses[~snap.fixed].sum())


# ------------------------------------------------------------------------ errors and table


def test_errors_are_the_block_standard_errors_of_linear_fields() -> None:
    rng = np.random.default_rng(15)
    base = cubic_lattice(1.0, 3, 3, 6, z0=1.0)
    snapshots = []
    for step in range(24):
        jitter = base + rng.normal(0.0, 0.1, size=base.shape)
        snapshots.append(make_snapshot(jitter, box=(3.0, 3.0), step=step))
    kernel = SlabKernel(np.arange(0.0, 8.0, 1.0))
    profiles = compute_profiles(snapshots, kernel=kernel, block_length=3)
    assert profiles.n_blocks == 8
    per_snapshot = np.stack([snapshot_moments(s, kernel)["volume"] for s in snapshots])
    blocks = block_means(per_snapshot, 3)
    assert_exact(profiles.value("phi"), blocks.mean(axis=0))
    assert_exact(profiles.error("phi"), blocks.std(axis=0, ddof=1) / math.sqrt(8),
                 scale=float(profiles.error("phi").max()))
    single = compute_profiles(snapshots[:1], kernel=kernel)
    assert np.all(np.isnan(single.error("phi"))) and not single.errors_adequate


def test_table_has_every_field_and_its_error() -> None:
    snap = sheared_lattice(0.1, 0.0, 0.0)
    table = compute_profiles([snap, snap]).table
    for name in REQUIRED_COLUMNS[1:] + FIELD_NAMES:
        assert name in table.columns and f"{name}_err" in table.columns
    assert table.columns[0] == "z" and {"z_low", "z_high"} <= set(table.columns)


def test_inconsistent_snapshots_are_refused() -> None:
    positions = cubic_lattice(1.0, 2, 2, 2, z0=1.0)
    a = make_snapshot(positions, tilt_deg=20.0)
    b = make_snapshot(positions, tilt_deg=21.0, step=1)
    with pytest.raises(ValueError, match="tilt_deg"):
        compute_profiles([a, b])


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda s: compute_profiles([s], bin_width=0.0), "bin_width"),
        (lambda s: compute_profiles([]), "snapshots"),
        (lambda s: GaussianKernel(np.arange(3.0), -1.0), "width"),
        (lambda s: SlabKernel(np.array([0.0, 2.0, 1.0])), "edges"),
        (lambda s: compute_profiles([s], block_length=5), "block_length"),
        (lambda s: snapshot_moments(
            make_snapshot(np.zeros((2, 3)), velocities=np.zeros((3, 3))),
            SlabKernel(np.arange(4.0))), "velocities"),
        (lambda s: snapshot_moments(
            make_snapshot(np.zeros((2, 3)), dimension=4), SlabKernel(np.arange(4.0))),
         "dimension"),
    ],
)
def test_bad_input_names_the_parameter(call, name: str) -> None:
    snap = make_snapshot(cubic_lattice(1.0, 2, 2, 2, z0=1.0))
    with pytest.raises(ValueError, match=name):
        call(snap)
