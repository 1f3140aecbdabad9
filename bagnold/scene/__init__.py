"""Scene: the engine-neutral contract of a run (TOML), and its initial configuration.

Takes a TOML file or dict; gives a validated, frozen :class:`Scene` and, from its seed, the
:class:`ParticleState` every engine starts from. The contact laws a scene may name, with
their defaults and closed forms, are the registry :mod:`bagnold.scene.laws`; the particle
state CSV (``[init] state_file``, a run's ``final_state.csv``) is
:mod:`bagnold.scene.state_file`. Imports nothing from later stages.
"""

from bagnold.scene.generate import ParticleState, build_initial_state
from bagnold.scene.model import Scene, SceneError, SceneWarning, load_scene

__all__ = ["ParticleState", "Scene", "SceneError", "SceneWarning", "build_initial_state",
           "load_scene"]
