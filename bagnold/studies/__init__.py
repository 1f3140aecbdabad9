"""Studies: the paper's claims as runnable studies, engine against engine.

Takes a study name, a preset (``smoke``: seconds, for CI; ``quick``: minutes on one machine;
``paper``: the paper's sizes and durations, hours) and the engines to use; runs every scene on
every engine into ``OUT/<study>/<scene>/<engine>/`` (run directories), analyses each one
(``profiles.csv``, ``bulk.json``) and writes the study table ``OUT/<study>/table.csv`` (one
row per scene x engine) and ``study.json``. It reads engines and analysis; it never imports
the report, which reads the table.
"""

from bagnold.studies.chute import PRESETS, chute_scenes, run_study

__all__ = ["PRESETS", "chute_scenes", "run_study"]
