"""Check: physics invariants of an engine as installed, for anyone's CI.

Contract: :func:`~bagnold.check.suite.run_suite` runs one suite (``fast`` or ``full``) of
cases (:mod:`~bagnold.check.cases`) on an engine (:func:`~bagnold.check.engines.
engine_under_test`: reference, or LAMMPS / LIGGGHTS / YADE found on PATH or at a given
executable) and compares each with an independent truth: the oracle of Eqs 1-7 with that
engine's documented deviations switched on (:mod:`~bagnold.check.oracle`), conservation
laws, brute force, the paper's force balance (Eqs 10-11). Each case reports how far the engine
is from the paper's law (shown) and from its own documented law (a failure above a tolerance
derived from dt and the integrator's order). ``bagnold check --engine NAME``; pytest plugin
``pytest --bagnold-engine NAME`` (:mod:`~bagnold.check.pytest_plugin`). With a user's
LAMMPS / LIGGGHTS input script (``--input``, :func:`~bagnold.check.user_input.
read_check_input`) the suite runs at that script's contact model and dt, and a ``paper
conformance`` group compares its constants with the paper's Table I
(:mod:`~bagnold.check.user_input`).
"""

from bagnold.check.cases import CaseResult
from bagnold.check.engines import engine_under_test
from bagnold.check.suite import SUITES, SuiteResult, run_suite
from bagnold.check.user_input import CheckInputError, InputSetup, read_check_input

__all__ = ["SUITES", "CaseResult", "CheckInputError", "InputSetup", "SuiteResult",
           "engine_under_test", "read_check_input", "run_suite"]
