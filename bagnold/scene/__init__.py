"""Scene: the engine-neutral contract of a run (TOML), and its initial configuration.

Takes a TOML file or dict; gives a validated, frozen :class:`Scene` and, from its seed, the
:class:`ParticleState` every engine starts from. Imports nothing from later stages.
"""

from bagnold.scene.generate import ParticleState, build_initial_state
from bagnold.scene.model import Scene, SceneError, load_scene

__all__ = ["ParticleState", "Scene", "SceneError", "build_initial_state", "load_scene"]
