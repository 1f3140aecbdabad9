"""Analysis: from snapshots of any engine to the continuum fields and fitted numbers of the paper.

Contract
--------
Takes run directories or :class:`bagnold.rundir.Snapshot` objects -- positions, velocities,
angular velocities, diameters, masses, fixed flags, box, tilt and the contact list with the force
on ``i`` by ``j`` and the branch vector ``r_i - r_j`` per contact -- whatever engine wrote them.
It imports no engine. Returns tidy :class:`pandas.DataFrame` tables and frozen result objects
whose numbers are :class:`Estimate` (value, one-sigma error, degrees of freedom). No field comes
without its error bar. Reduced units d = m = g = 1; stresses compressive positive (Eq 10).

Modules (Ertas et al. 2000 equation numbers in their docstrings):

* :mod:`~bagnold.analysis.profiles` -- depth profiles phi, rho, v, temperature, shear rate and
  the stress tensor (kinetic + contact) by slabs, a Gaussian or the Lucy polynomial (MercuryCG's
  default kernel) (:func:`compute_profiles`, :class:`LucyKernel`, :func:`make_kernel`);
* :mod:`~bagnold.analysis.coarse_grain` -- the same fields on an x-z grid
  (:func:`compute_xz_fields`), time-resolved at a stride (:func:`time_resolved_fields`), over
  a chosen window (:func:`select_window`), and the field files ``fields_z``, ``fields_xz``,
  ``fields_time`` (CSV, Parquet) and ``fields.json`` (:func:`write_fields`);
* :mod:`~bagnold.analysis.statistics` -- autocorrelation, block averaging, jackknife;
* :mod:`~bagnold.analysis.steady_state` -- plateau start and the steady / transient /
  accelerating / stopped verdict (:func:`detect_steady_state`);
* :mod:`~bagnold.analysis.fits` -- Eqs 8-11, Bagnold scaling with and without offset, Bagnold
  velocity profile, normal stress anomaly, sigma_yy deficit; :func:`check_eq10`,
  :func:`check_eq11` (the force-balance invariants for CI);
* :mod:`~bagnold.analysis.bulk` -- the bulk region of constant phi and
  :func:`analyze_run_dir`, which writes ``profiles.csv`` and ``bulk.json`` beside the run.

Example::

    from bagnold.analysis import analyze_run_dir
    result = analyze_run_dir("runs/chute2d")          # writes profiles.csv and bulk.json
    assert result.bulk.eq10.holds and result.bulk.eq11.holds
    print(result.bulk.phi, result.steady_state.regime)
"""

from bagnold.analysis.bulk import (
    BulkAnalysis,
    BulkRegion,
    RunAnalysis,
    analyze_profiles,
    analyze_run_dir,
    find_bulk_region,
    summary_table,
)
from bagnold.analysis.coarse_grain import (
    TimeResolvedFields,
    XZFields,
    XZGrid,
    compute_xz_fields,
    select_window,
    time_resolved_fields,
    write_fields,
)
from bagnold.analysis.fits import (
    AngleOfRepose,
    BagnoldStressFit,
    BagnoldVelocityFit,
    BalanceCheck,
    EffectiveSurfaceFit,
    FitResult,
    PackingFractionFit,
    bagnold_shear_rate_squared,
    bagnold_velocity_profile,
    balance_check,
    check_eq10,
    check_eq11,
    estimate_angle_of_repose,
    fit_bagnold_stress,
    fit_bagnold_velocity_profile,
    fit_effective_surface,
    fit_phi_tilt_2d,
    fit_phi_tilt_3d,
    normal_stress_anomaly,
    normal_stress_eq10,
    phi_tilt_2d,
    phi_tilt_3d,
    shear_stress_eq11,
    transverse_stress_deficit,
)
from bagnold.analysis.profiles import (
    FIELD_NAMES,
    DepthProfiles,
    GaussianKernel,
    LucyKernel,
    SlabKernel,
    compute_profiles,
    fields_from_moments,
    make_kernel,
    snapshot_moments,
)
from bagnold.analysis.statistics import (
    BlockAverage,
    Estimate,
    autocorrelation,
    binomial_acceptance,
    block_average,
    jackknife,
    mean_with_error,
    statistical_inefficiency,
)
from bagnold.analysis.steady_state import (
    FlowRegime,
    PlateauAssessment,
    SteadyState,
    assess_plateau,
    detect_steady_state,
    find_plateau_start,
    series_from_snapshots,
)

__all__ = [
    "FIELD_NAMES",
    "AngleOfRepose",
    "BagnoldStressFit",
    "BagnoldVelocityFit",
    "BalanceCheck",
    "BlockAverage",
    "BulkAnalysis",
    "BulkRegion",
    "DepthProfiles",
    "EffectiveSurfaceFit",
    "Estimate",
    "FitResult",
    "FlowRegime",
    "GaussianKernel",
    "LucyKernel",
    "PackingFractionFit",
    "PlateauAssessment",
    "RunAnalysis",
    "SlabKernel",
    "SteadyState",
    "TimeResolvedFields",
    "XZFields",
    "XZGrid",
    "analyze_profiles",
    "analyze_run_dir",
    "assess_plateau",
    "autocorrelation",
    "bagnold_shear_rate_squared",
    "bagnold_velocity_profile",
    "balance_check",
    "binomial_acceptance",
    "block_average",
    "check_eq10",
    "check_eq11",
    "compute_profiles",
    "compute_xz_fields",
    "detect_steady_state",
    "estimate_angle_of_repose",
    "fields_from_moments",
    "find_bulk_region",
    "find_plateau_start",
    "fit_bagnold_stress",
    "fit_bagnold_velocity_profile",
    "fit_effective_surface",
    "fit_phi_tilt_2d",
    "fit_phi_tilt_3d",
    "jackknife",
    "make_kernel",
    "mean_with_error",
    "normal_stress_anomaly",
    "normal_stress_eq10",
    "phi_tilt_2d",
    "phi_tilt_3d",
    "select_window",
    "series_from_snapshots",
    "shear_stress_eq11",
    "snapshot_moments",
    "statistical_inefficiency",
    "summary_table",
    "time_resolved_fields",
    "transverse_stress_deficit",
    "write_fields",
]
