"""Event location helpers: pure functions, shared by the hybrid automaton (its
own flow) and the master (guards on signals of other rollback-capable blocks)."""

from __future__ import annotations

from typing import Callable

__all__ = ["bracket_root"]


def bracket_root(f: Callable[[float], float], a: float, b: float, fa: float, fb: float,
                 tol: float, max_iter: int = 200) -> tuple[float, float]:
    """Shrink ``[a, b]`` with ``f(a) <= 0 < f(b)`` below width ``tol`` (Illinois regula
    falsi, bisection after 60 iterations); returns the final ``(a, b)``.

    The far end ``b`` is the event's right side (``f > 0``): the callers take the edge
    there, so its guard holds and the reverse edge's guard does not.
    """
    side = 0
    for it in range(max_iter):
        if b - a <= tol:
            break
        c = b - fb * (b - a) / (fb - fa) if it < 60 else 0.5 * (a + b)
        if not (a < c < b):
            c = 0.5 * (a + b)
            if not (a < c < b):
                break  # the bracket is one ulp wide
        fc = f(c)
        if fc > 0.0:
            b, fb = c, fc
            if side == 1:
                fa *= 0.5
            side = 1
        else:
            a, fa = c, fc
            if side == -1:
                fb *= 0.5
            side = -1
    return a, b
