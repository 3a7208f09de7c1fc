"""Plants: what the simulated arm does with the held input over one sample.

A plant is any object with ``step(x, u, tau_h, alpha, c_task, f_int, dt) -> x_next``
(arrays of shape (nx,), (nu,), (n,)) and ``end_effector(x) -> p`` (at least x, y).
:class:`ModelPlant` integrates the model's own ``xdot`` Function by one RK4 step
under zero-order hold (the simulator of the paper's study); a user's plant (another
arm, another integrator) is passed to :func:`cogsym.sim.simulate.simulate` instead.
"""

from __future__ import annotations

import numpy as np

from cogsym.compile.runtime import LoadedModel


class ModelPlant:
    """RK4 over dt of xdot = f + g u + D tau_h of the loaded model, u, tau_h, alpha, C, F_int held."""

    def __init__(self, loaded: LoadedModel):
        self._xdot = loaded["xdot"].bind()
        self._kin = loaded["kinematics"].bind()

    def _f(self, x: np.ndarray) -> np.ndarray:
        self._xdot.inputs["x"][:] = x
        self._xdot()
        return self._xdot.outputs["xdot"].copy()

    def step(self, x, u, tau_h, alpha, c_task, f_int, dt: float) -> np.ndarray:
        i = self._xdot.inputs
        i["u"][:], i["tau_h"][:], i["alpha"][:], i["c_task"][:], i["f_int"][:] = u, tau_h, alpha, c_task, f_int
        k1 = self._f(x)
        k2 = self._f(x + 0.5 * dt * k1)
        k3 = self._f(x + 0.5 * dt * k2)
        k4 = self._f(x + dt * k3)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def end_effector(self, x) -> np.ndarray:
        self._kin.inputs["x"][:] = x
        self._kin()
        return self._kin.outputs["p"].copy()
