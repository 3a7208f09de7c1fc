"""The one integrator of cogsym's plants and of its hold certificate: the classical Runge-Kutta
method over a zero-order hold, for numpy arrays and CasADi expressions alike.

Over a hold of ``dt`` cut into ``substeps`` sub-steps of h = dt / substeps, from x_0 = x(t_k),

    k1 = f(x_j, j),  k2 = f(x_j + h/2 k1, j),  k3 = f(x_j + h/2 k2, j),  k4 = f(x_j + h k3, j)
    x_{j+1} = x_j + h/6 (k1 + 2 k2 + 2 k3 + k4),   j = 0 .. substeps - 1

(the sub-step ``j`` is what a human torque that changes within the hold reads, at its start
j h; the held input is in ``f``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any


def rk4(f: Callable[[Any], Any], x, h: float):
    """One Runge-Kutta step of x' = f(x) over h."""
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def hold_path(f: Callable[[Any, int], Any], x, dt: float, substeps: int) -> Iterator[Any]:
    """The states x_1 .. x_substeps at the ends of the sub-steps of one hold (module docstring),
    x' = f(x, j) on sub-step j."""
    h = dt / substeps
    for j in range(substeps):
        x = rk4(lambda y: f(y, j), x, h)  # noqa: B023 (called before j moves on)
        yield x
