"""Fig 3 as the paper draws it, on the constructed pile of test_bulk (exact Eq 10 stresses,
Bagnold's velocity profile ``v = 10 - a (z_top - z)^{3/2}`` plus noise): the bulk region below
the first six layers, the strain rate from a fit over it, and fits that fail say why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bagnold.analysis.bulk import (
    FIG3_SURFACE_LAYERS,
    analyze_profiles,
    fig3_bagnold,
    fig3_region,
    find_bulk_region,
)
from bagnold.analysis.statistics import critical_value
from tests.analysis import test_bulk
from tests.analysis.test_bulk import AMPLITUDE, MASS_DENSITY, TILT, Z_TOP, pile_profiles


def test_the_fig3_bulk_is_the_constant_phi_slices_below_the_first_six_layers() -> None:
    profiles = pile_profiles(velocity_noise=0.05)
    bulk = find_bulk_region(profiles)
    region = fig3_region(profiles)
    assert region.found and FIG3_SURFACE_LAYERS == 6.0
    # the pile's surface is at z_top = 17.5 (half density between the last layers)
    assert region.z_high <= region.surface_z - FIG3_SURFACE_LAYERS
    assert region.z_high > region.surface_z - FIG3_SURFACE_LAYERS - 1.0  # nothing more cut
    # away from the bottom: the three looser bottom layers (12, 14, 16 disks) are out
    assert region.z_low >= 3.0 and region.z_low == bulk.z_low
    assert np.all(region.mask <= bulk.mask)  # a subset of the constant-phi bulk
    described = fig3_bagnold(profiles).describe_region()
    assert f"{FIG3_SURFACE_LAYERS:g} layers below the surface" in described
    assert f"z = {region.z_low:.3g} to {region.z_high:.3g}" in described


def test_the_strain_rate_from_a_fit_recovers_bagnolds_coefficient() -> None:
    """tau = rho g sin(theta) (z_top - z) and dv/dz = 1.5 a (z_top - z)^{1/2} give A = rho g
    sin(theta) / (2.25 a^2), no offset. The fitted cubic's derivative differs from the exact
    one by a truncation computed here from the exact profile (numpy's own least squares, at
    the same slices); A ~ rate^-2 doubles it; the noise adds the jackknife error."""
    profiles = pile_profiles(snapshots=48, velocity_noise=0.05)
    fig3 = analyze_profiles(profiles).fig3
    assert fig3 is not None and fig3.degree == 3 and fig3.without_offset is not None
    z = fig3.z
    exact_rate = 1.5 * AMPLITUDE * np.sqrt(Z_TOP - z)
    cubic = np.polyfit(z - z.mean(), -AMPLITUDE * (Z_TOP - z) ** 1.5, 3)
    truncation = float(np.max(np.abs(np.polyval(np.polyder(cubic), z - z.mean()) / exact_rate
                                     - 1.0)))
    truth = MASS_DENSITY * math.sin(math.radians(TILT)) / (2.25 * AMPLITUDE**2)
    a = fig3.without_offset.coefficient
    allowed = 2.0 * truncation * truth + critical_value(0.999, a.dof) * a.error
    assert abs(a.value - truth) <= allowed, (a, truth, allowed)
    assert 0 < a.error < 0.1 * a.value  # a sane error: jackknife over time blocks
    # the strain rate itself, slice by slice, within truncation and noise
    assert np.all(np.abs(fig3.strain_rate - exact_rate)
                  <= truncation * exact_rate + critical_value(0.999, a.dof)
                  * fig3.strain_rate_err)
    # and the offset: none (Eq 10's stress is exactly rho g sin(theta) times the depth)
    offset = fig3.with_offset.offset
    assert abs(offset.value) <= critical_value(0.999, offset.dof) * offset.error \
        + 2.0 * truncation * truth * float(np.max(exact_rate**2))


def test_a_pile_without_shear_gives_no_bagnold_number_and_says_why(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Plug flow (a = 0): the strain rate is noise, A is not determined -- no number."""
    monkeypatch.setattr(test_bulk, "AMPLITUDE", 0.0)
    fig3 = analyze_profiles(pile_profiles(velocity_noise=0.05)).fig3
    assert fig3.without_offset is None and fig3.with_offset is None
    for key in ("with_offset", "without_offset"):
        assert fig3.reasons[key], key
    payload = fig3.to_dict()
    assert payload["without_offset"] is None and payload["reasons"]["without_offset"]
    row = analyze_profiles(pile_profiles(velocity_noise=0.05)).to_row()
    assert math.isnan(row["fig3_coefficient_no_offset"])  # a table cell, not a number


def test_a_bulk_too_thin_to_fit_a_strain_rate_is_refused_with_the_reason() -> None:
    profiles = pile_profiles(velocity_noise=0.05)
    thin = fig3_bagnold(profiles, fig3_region(profiles, surface_layers=11.0))
    assert thin.with_offset is None and thin.without_offset is None
    assert "too few" in thin.reasons["with_offset"] or "no bulk" in thin.reasons["with_offset"]
