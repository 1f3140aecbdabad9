"""The "add an engine adapter" recipe (docs/adapters.md), followed with a toy engine: one
Adapter subclass and one registry entry, and the engine runs through every shared part
(run directory, series, snapshots, manifest, analysis, the command line's choices)."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bagnold import adapters, cli
from bagnold.adapters.base import (
    ENGINE_OUTPUT,
    Adapter,
    AtomFrame,
    ContactFrame,
    Deviation,
    EngineJob,
)
from bagnold.manifest import verify_manifest
from bagnold.rundir import read_snapshots
from bagnold.scene import ParticleState, Scene, integrators
from bagnold.scene.model import SceneError

# The toy engine: free flight under Eq 7's gravity, no contacts (exact for ballistic grains),
# reading numbers from a JSON file and printing one "step N" line per output step.
TOY_ENGINE = '''
import json, sys
import numpy as np
job = json.load(open(sys.argv[1]))
x = np.array(job["positions"]); v = np.array(job["velocities"]); fixed = np.array(job["fixed"])
g = np.array(job["gravity"]); dt = job["dt"]
frames = []
for step in range(job["steps"] + 1):
    if step % job["every"] == 0:
        frames.append({"step": step, "x": x.tolist(), "v": v.tolist()})
        print(f"step {step}", flush=True)
    if step == job["steps"]:
        break
    move = ~fixed
    x[move] += v[move] * dt + 0.5 * g * dt * dt
    v[move] += g * dt
json.dump(frames, open(job["output"], "w"))
'''


class ToyAdapter(Adapter):
    name = "toy"
    executable = Path(sys.executable).name
    install_hint = "none: it is Python"
    integrators = (integrators.VELOCITY_VERLET.name,)
    mpi = False

    def executable_path(self) -> str | None:
        return sys.executable

    def version(self) -> str | None:
        return "toy 1.0"

    def check_scene(self, scene: Scene, mpi_ranks: int | None) -> None:
        if mpi_ranks not in (None, 1):
            raise SceneError("the toy engine has no MPI")

    def deviations(self, scene: Scene) -> list[dict[str, str]]:
        return [Deviation("no-contacts", "Eqs 1-6", "grains never touch: free flight only",
                          "everything but ballistic motion").to_dict()]

    def mapping(self, scene: Scene) -> dict[str, Any]:
        return {"dt": scene.run.dt, "derivation": "free flight: x += v dt + g dt^2 / 2"}

    def prepare(self, scene: Scene, state: ParticleState, out: Path, total_steps: int,
                threads: int, mpi_ranks: int | None) -> EngineJob:
        script = out / "toy_engine.py"
        script.write_text(TOY_ENGINE)
        every = min(scene.run.series_every, scene.run.sample_every)
        job = {"positions": state.positions.tolist(), "velocities": state.velocities.tolist(),
               "fixed": state.fixed.tolist(), "gravity": list(scene.gravity.vector),
               "dt": scene.run.dt, "steps": total_steps, "every": every,
               "output": str(out / ENGINE_OUTPUT / "frames.json")}
        input_file = out / "toy_input.json"
        input_file.write_text(json.dumps(job))
        return EngineJob([sys.executable, str(script), str(input_file)], input_file, {},
                         step_of_line=lambda line: int(line.split()[1])
                         if line.startswith("step ") else None,
                         is_error_line=lambda line: line.startswith("Traceback"),
                         variant="free-flight", integrator=integrators.VELOCITY_VERLET.name,
                         extra={"ids": state.ids})

    def read_output(self, job: EngineJob, scene: Scene, out: Path
                    ) -> tuple[Iterable[AtomFrame], Iterable[AtomFrame], dict[int, ContactFrame]]:
        frames = json.loads((out / ENGINE_OUTPUT / "frames.json").read_text())
        ids = np.asarray(job.extra["ids"])

        def atoms() -> Iterator[AtomFrame]:
            for f in frames:
                x, v = np.array(f["x"]), np.array(f["v"])
                yield AtomFrame(int(f["step"]), ids, x, v, np.zeros_like(v))

        series = [f for f in atoms() if f.step % scene.run.series_every == 0]
        samples = [f for f in atoms() if f.step % scene.run.sample_every == 0]
        return series, samples, {}


@pytest.fixture
def toy_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    # step 2 of the recipe: one entry in the registry
    monkeypatch.setitem(adapters._ADAPTERS, "toy", ToyAdapter)


def _scene() -> Scene:
    return Scene.from_dict({
        "name": "toy-flight", "dimension": 3, "seed": 3, "box": {"lx": 6.0, "ly": 6.0},
        "gravity": {"tilt_deg": 20.0}, "bottom": {"kind": "none"},
        "fill": {"count": 20, "packing_fraction": 0.05},
        "run": {"dt": 1e-4, "steps": 2000, "sample_every": 500, "series_every": 250},
    })


def test_a_toy_adapter_runs_through_every_shared_part(toy_registered: None,
                                                      tmp_path: Path) -> None:
    assert "toy" in adapters.engine_names()
    assert adapters.capabilities()["toy"] == {"integrators": ("velocity-verlet",),
                                              "mpi": False, "laws": (), "own_laws": {}}
    # the toy has no mapping table: it expresses no law, so each paper system says why
    systems = adapters.capabilities(deviations=True)["toy"]["systems"]
    assert set(systems) == {"3d", "2d"}
    assert all("no mapping of law" in s["unsupported"] for s in systems.values())
    parser = cli.build_parser()
    args = parser.parse_args(["run", "scene.toml", "--engine", "toy"])
    assert args.engine == "toy"
    scene = _scene()
    out = tmp_path / "run"
    adapter = adapters.get_adapter("toy")
    summary = adapter.run_scene(scene, out)
    assert summary.completed and summary.steps == 2000 and summary.engine == "toy"
    assert [d["id"] for d in summary.deviations] == ["no-contacts"]
    # the run directory is the common format: snapshots with Eq 7 free flight in them
    snaps = read_snapshots(out)
    assert [s.step for s in snaps] == [500, 1000, 1500, 2000]
    first, last = snaps[0], snaps[-1]
    elapsed = last.time - first.time
    gravity = first.gravity_vector
    mobile = ~first.fixed
    expected = first.velocities[mobile] + gravity * elapsed
    assert np.allclose(last.velocities[mobile], expected, atol=1e-9)
    # the manifest is written last and verifies
    assert verify_manifest(out).ok
    assert (out / "series.csv").exists() and (out / "final_state.csv").exists()
    # unknown engines are still refused, naming the registered ones (toy among them)
    with pytest.raises(adapters.UnknownEngineError, match="toy"):
        adapters.get_adapter("nope")
