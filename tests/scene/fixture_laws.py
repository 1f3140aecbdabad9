"""A law registered only by the tests, to exercise the registry itself.

``hooke-unbuilt``: the built-in ``hooke-mass-damped`` law (``bagnold.scene.laws``, the worked
example of docs/laws.md) under another name and with a C++ policy that does not exist, so
that registration, validation and the reference engine's refusal of a law it was not
compiled for can be checked without touching the built-in laws.
"""

from __future__ import annotations

import dataclasses

from bagnold.scene import laws

NAME = "hooke-unbuilt"
UNBUILT = dataclasses.replace(laws.HOOKE_MASS_DAMPED, name=NAME, cpp_policy="NoSuchPolicy")
