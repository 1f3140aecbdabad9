"""Audit: is a recorded run intact, and does it reproduce?

Contract: :mod:`~bagnold.manifest` writes ``manifest.json`` into every run directory
(sha256 of each file, provenance, environment) and verifies it; :mod:`~bagnold.audit.rerun`
reruns the recorded scene in a temporary directory and compares it with the record --
bitwise for the reference engine at the recorded thread count, statistically (bulk phi,
mean v_x, stress ratio shown equivalent within stated margins over a steady plateau,
:func:`~bagnold.audit.rerun.judge_equivalence`) for engines that cannot promise bitwise
reproduction -- and names what differs in the environment. ``bagnold audit RUN_DIR``.
"""

from bagnold.manifest import (
    MANIFEST,
    Verification,
    read_manifest,
    verify_manifest,
    write_manifest,
)

__all__ = ["MANIFEST", "Verification", "read_manifest", "verify_manifest", "write_manifest"]
