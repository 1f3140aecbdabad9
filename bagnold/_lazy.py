"""scipy's routines that bagnold's early stages use, imported on first call: importing
bagnold (the command line's start, the check plugin's collection) does not pay for
scipy.integrate, scipy.optimize and scipy.spatial until one is needed."""

from __future__ import annotations

from typing import Any


def solve_ivp(*args: Any, **kwargs: Any) -> Any:
    from scipy.integrate import solve_ivp as real

    return real(*args, **kwargs)


def brentq(*args: Any, **kwargs: Any) -> Any:
    from scipy.optimize import brentq as real

    return real(*args, **kwargs)


def cKDTree(*args: Any, **kwargs: Any) -> Any:  # noqa: N802 (scipy's name)
    from scipy.spatial import cKDTree as real

    return real(*args, **kwargs)
