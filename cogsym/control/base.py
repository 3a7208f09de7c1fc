"""The controller interface: every controller takes a :class:`StepInputs` and returns a :class:`StepResult`.

Three controllers implement it, interchangeably (the simulator does not know which
it runs):

* :class:`cogsym.control.cbf_qp.CbfQpController`: the CBF-QP (24) with clarabel
  (the reference path, any slack penalty);
* :class:`cogsym.control.fast.FastStep`: the same step generated as C (the fast path);
* :class:`cogsym.control.mpc.controller.MpcController`: the MPC of (15).

A controller is made for one model, one method and one human-torque bound;
``reset()`` forgets what it carries between steps (the MPC's warm start), so the
same object can run another scenario.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from cogsym.errors import ControlInputError
from cogsym.status import Status

#: alpha may exceed [eps, 1 - eps] by this much: the authority law's rounding (the C step allows the same)
ALPHA_ROUNDING = 1e-12


@dataclass(frozen=True, slots=True)
class StepInputs:
    """What one control step is given at sample ``k``: the state x (2n+2,) = [q, qd, A, T],
    the authority alpha, C(t), F_int(t), whether the operator is disturbed, and the
    reference q_d, qd_d, qdd_d (n,). The MPC reads its horizon's reference from ``k``."""

    x: np.ndarray
    alpha: float
    c_task: float
    f_int: float
    disturbed: bool
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    k: int = 0


@dataclass(kw_only=True)
class StepResult:
    """Everything one control step decided (shapes: nu, m, (m, nu)): the rows
    ``rows_A u <= rows_b`` it was given (the trajectory's columns of the same names), its input,
    their slacks and residuals, the barriers h and the robust margins delta.

    ``status`` is the step's :class:`~cogsym.status.Status` flags; ``message`` the
    solver's own words (clarabel's status, the MPC's return status) or ``""``."""

    u: np.ndarray
    u_nom: np.ndarray
    slack: np.ndarray
    residual: np.ndarray  # a_i u - b_i: > 0 means the row needed slack
    h: np.ndarray
    delta: np.ndarray
    rows_A: np.ndarray
    rows_b: np.ndarray
    status: Status
    message: str
    iterations: int
    solve_time_s: float
    #: the sampled-data and mass-uncertainty margins of each row at u (zeros: none)
    margin_sd: np.ndarray | None = None
    margin_unc: np.ndarray | None = None

    @property
    def fallback(self) -> bool:
        return bool(self.status & Status.FALLBACK)

    @property
    def status_text(self) -> str:
        """The log's words for this step (:func:`status_text`)."""
        return status_text(self.status, self.message)


def status_text(status: Status, message: str = "") -> str:
    """The log's words for a step: the message when it solved (``"ok"`` without one), else
    the flags, followed by the message if there is one."""
    if status == Status.OK:
        return message or "ok"
    return status.describe() + (f": {message}" if message else "")


class Controller(abc.ABC):
    """One model's controller for one method (see the module docstring)."""

    method: str

    @abc.abstractmethod
    def step(self, inputs: StepInputs) -> StepResult:
        """The input u = [tau_r, u_A] to hold over the next sample, and the step's diagnostics."""

    def reset(self) -> None:
        """Forget any state carried between steps (nothing for a CBF-QP)."""


def check_step_inputs(inp: StepInputs, *, n: int, eps: float) -> None:
    """Raise :class:`~cogsym.errors.ControlInputError` naming the first input that is not
    finite or outside the model's domain: x (2n+2,) with A, T in [0, 1]; alpha in
    [eps, 1 - eps]; c_task, f_int scalars; references (n,)."""
    x = np.asarray(inp.x, dtype=float)
    if x.shape != (2 * n + 2,):
        raise ControlInputError(f"x has shape {x.shape}: expected ({2 * n + 2},) = [q, qd, A, T]")
    for name in ("x", "alpha", "c_task", "f_int", "q_d", "qd_d", "qdd_d"):
        v = np.asarray(getattr(inp, name), dtype=float)
        if name.startswith("q") and v.shape != (n,):
            raise ControlInputError(f"{name} has shape {v.shape}: expected ({n},)")
        if not np.all(np.isfinite(v)):
            raise ControlInputError(f"{name} = {v} is not finite: every controller input must be finite")
    if not (eps - ALPHA_ROUNDING <= inp.alpha <= 1.0 - eps + ALPHA_ROUNDING):
        raise ControlInputError(f"alpha = {inp.alpha!r} is outside [eps, 1 - eps] = [{eps:g}, {1 - eps:g}] "
                                "(authority.eps): the authority law never leaves it")
    for name, i in (("A", 2 * n), ("T", 2 * n + 1)):
        if not 0.0 <= x[i] <= 1.0:
            raise ControlInputError(f"{name} = x[{i}] = {x[i]!r} is outside [0, 1], the domain of attention and trust")
