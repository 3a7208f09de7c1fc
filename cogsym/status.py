"""The status word of one control step: bit flags shared by every controller and the C step.

The generated C header carries the same values as an ``enum`` (``<M>_STATUS_*``,
see :mod:`cogsym.codegen.step`), so a status read from C and one made in Python
mean the same. 0 (``OK``) is a step whose own solution passed its own check.
``FALLBACK`` is set whenever the applied input is not the controller's solution
but the documented brake (see :mod:`cogsym.control.cbf_qp`); the other bits say why.
"""

from __future__ import annotations

from enum import IntFlag


class Status(IntFlag):
    """The status word of a control step (bit flags; ``Status.OK`` is 0). ``Status(word)`` names
    the bits that are set."""

    OK = 0
    #: the QP solver stopped without a solution (iteration cap, or clarabel not "Solved")
    QP_NOT_CONVERGED = 1
    #: the QP's answer failed the step's own check (a row, the box or a multiplier off)
    KKT_CHECK_FAILED = 2
    #: the applied input is the brake, not the controller's solution
    FALLBACK = 4
    #: an input was not finite
    NONFINITE_INPUT = 8
    #: an input was outside the model's domain (alpha, A, T, tau_h_max, dt, method)
    INPUT_OUT_OF_RANGE = 16
    #: the brake itself overflowed: the applied torque is zero
    BRAKE_NOT_FINITE = 32
    #: the rows or the nominal input were not finite at this state
    ROWS_NOT_FINITE = 64
    #: a generated function returned an error code
    FUNCTION_FAILED = 128
    #: the MPC's NLP solve failed
    MPC_FAILED = 512
    #: the MPC's solve took longer than mpc.time_budget_s
    OVER_BUDGET = 1024
    #: the MPC's warm start failed and it was solved again from the cold start
    COLD_RESTART = 2048
    #: the input after the last re-solve still fails its own sampled-data / uncertainty
    #: margins (cogsym.symbolic.margins): applied, but the margin's guarantee does not hold
    MARGIN_UNMET = 4096
    #: the hard rows admitted no input together: the lexicographic relaxation (obstacles, then joint
    #: limits, then speed) paid the least slack it could on them, logged per row in ``slack``;
    #: outside the guarantee, the step's best effort
    HARD_RELAXED = 8192
    #: not a failure: the QP's input stayed short of its margins after the last re-solve, and the
    #: applied input is the one nearest it on the segment toward the brake that meets them
    MARGIN_BLENDED = 16384

    def describe(self) -> str:
        """``"ok"`` or the set bits' names joined by ``+`` (lower case)."""
        if self == Status.OK:
            return "ok"
        return "+".join(f.name.lower() for f in Status if f and f in self)


#: the bits a step whose QP solved may carry (its message is the solver's)
SOLVED_BITS = Status.MARGIN_UNMET | Status.HARD_RELAXED | Status.MARGIN_BLENDED

#: the bits the C step can set (the others are Python controllers' own)
C_STEP_BITS = (Status.QP_NOT_CONVERGED | Status.KKT_CHECK_FAILED | Status.FALLBACK | Status.NONFINITE_INPUT
               | Status.INPUT_OUT_OF_RANGE | Status.BRAKE_NOT_FINITE | Status.ROWS_NOT_FINITE
               | Status.FUNCTION_FAILED | Status.MARGIN_UNMET | Status.HARD_RELAXED
               | Status.MARGIN_BLENDED)
