# %% [markdown]
# # From a Scene to a depth profile
#
# A notebook in Jupytext's percent format: open it in Jupyter (`jupytext --to notebook`, or
# JupyterLab with the Jupytext extension), or run it as a script:
#
#     python examples/notebook_profile.py   # runs/notebook_profile/ and notebook_profile.png
#
# It builds a small 2D chute (400 disks on a rough base, tilted 22°, the paper's 2D linear
# law with Table I constants), runs it on the reference engine with a progress callback,
# analyses the run directory and plots the packing fraction φ(z) and the flow velocity
# v_x(z). About 5 s on one core; `tests/test_notebook_example.py` runs it in CI.
# Reduced units: d = m = g = 1.

# %%
import os
from pathlib import Path

from matplotlib.figure import Figure  # a Figure draws with Agg: no GUI backend, no pyplot

from bagnold.analysis import analyze_run_dir
from bagnold.progress import RunProgress
from bagnold.reference_engine import run_scene
from bagnold.scene import Scene

OUT = Path(os.environ.get("BAGNOLD_EXAMPLE_OUT", "runs/notebook_profile"))

# %% [markdown]
# ## The Scene
#
# The same keys as a scene TOML file (docs/scene.md). The fill starts loose and falls onto
# the base; from t ≈ 6 √(d/g) on it is a dense pile flowing down the incline (the kinetic
# energy levels off). A run this short is too short to show a steady state within its
# error bars, and the analysis says so.

# %%
scene = Scene.from_dict({
    "name": "notebook-profile",
    "dimension": 2,
    "seed": 1,
    "inertia": "disk",
    "box": {"lx": 20.0},
    "gravity": {"tilt_deg": 22.0},
    "contact": {"law": "linear"},  # Table I: kn = 2e5, tau_n = 8.375e-5, mu = 0.5
    "bottom": {"kind": "regular-array", "diameter": 2.0},
    "fill": {"count": 400, "packing_fraction": 0.5},
    "run": {"dt": 1e-4, "steps": 120_000, "sample_every": 2000, "threads": 1},
})
print(scene.name, scene.dimension, "D:", scene.run.steps, "steps of dt =", scene.run.dt,
      "| stable bound:", scene.time_step_bound().describe())

# %% [markdown]
# ## Run it, watching its progress
#
# `progress=True` would show a tqdm bar here (plain lines in a log); a callable receives a
# `RunProgress` record (step, total steps, time, kinetic energy, particle-steps/s, ETA)
# after each chunk of steps. This one keeps the records and prints every 25 %.

# %%
records: list[RunProgress] = []


def on_progress(p: RunProgress) -> None:
    if not records or int(4 * p.fraction) > int(4 * records[-1].fraction):
        rate = (p.particle_steps_per_second or 0.0) / 1e6
        print(f"step {p.step:>7d}/{p.total_steps}  t = {p.time:5.2f}  "
              f"KE = {p.kinetic_energy:9.3f}  {rate:5.1f} M particle-steps/s  "
              f"ETA {p.eta_seconds or 0.0:4.1f} s")
    records.append(p)


summary = run_scene(scene, OUT, progress=on_progress, overwrite=True)
print("completed:", summary["completed"], "| wall seconds:", round(summary["wall_seconds"], 2))

# %% [markdown]
# ## Analyse the run directory
#
# `analyze_run_dir` averages the snapshots over the steady window (here: the last half,
# with a warning that the flow is not steady yet), writes `profiles.csv` and `bulk.json`,
# and finds the bulk region of constant φ.

# %%
analysis = analyze_run_dir(OUT)
profile = analysis.profiles.table
bulk = analysis.bulk
for warning in analysis.warnings:
    print("warning:", warning[:120] + ("..." if len(warning) > 120 else ""))
print("bulk:", f"{bulk.region.z_low:g} < z < {bulk.region.z_high:g},", "phi =", bulk.phi)
profile[["z", "phi", "phi_err", "vx", "vx_err"]].dropna().round(3)

# %% [markdown]
# ## Plot φ(z) and v_x(z)

# %%
fig = Figure(figsize=(10, 4), layout="constrained")
ax_phi, ax_vx, ax_ke = fig.subplots(1, 3)
occupied = profile[profile["phi"] > 0.05]
ax_phi.errorbar(occupied["phi"], occupied["z"], xerr=occupied["phi_err"], fmt="o-", ms=3)
ax_phi.set(xlabel="packing fraction φ", ylabel="height z / d", title="φ(z)")
ax_vx.errorbar(occupied["vx"], occupied["z"], xerr=occupied["vx_err"], fmt="o-", ms=3,
               color="C1")
ax_vx.set(xlabel="v_x / √(gd)", title="v_x(z)")
if bulk.region.found:
    for ax in (ax_phi, ax_vx):
        ax.axhspan(bulk.region.z_low, bulk.region.z_high, color="0.9", zorder=0,
                   label="bulk")
    ax_phi.legend(loc="center left")
ax_ke.plot([p.time for p in records], [p.kinetic_energy for p in records], color="C2")
ax_ke.set(xlabel="t / √(d/g)", ylabel="kinetic energy / mgd",
          title="from the progress callback")
png = OUT.with_name(OUT.name + ".png")  # beside the run directory, not in it
fig.savefig(png, dpi=100)
print("figure:", png)
fig  # noqa: B018 -- a notebook shows the cell's last value: the figure
