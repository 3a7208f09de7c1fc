"""Barrier declarations and their automatic high-order robust CBF rows (Section 3.1).

A :class:`Barrier` declares ``h(x)`` (a scalar SX expression built from an
:class:`~cogsym.system.AugmentedSystem`), its class-K functions and whether it is
hard or soft. :func:`derive` finds the relative degree r of h with respect to u
from the symbolic dependency structure and builds the chain

    psi_0 = h,        psi_i = Lf psi_{i-1} + class_k_i(psi_{i-1}),   i = 1 .. r-1,

where Lg psi_i = 0 (structurally) for i < r - 1. The robust HOCBF condition on the
last element,

    Lf psi_{r-1} + Lg psi_{r-1} u + Ld psi_{r-1} tau_h + class_k_r(psi_{r-1}) >= 0
    for every ||tau_h|| <= tau_h_max,

is written as one affine row ``a(x) u <= b(x)`` with

    a = -Lg psi_{r-1},   delta = ||Ld psi_{r-1}||_2 tau_h_max,
    b = Lf psi_{r-1} + class_k_r(psi_{r-1}) - delta.

For r = 2 and linear class-K this is eq. (18)-(19) of the paper; for r = 1, (20)-(23).
Lie derivatives treat alpha, C(t) and F_int(t) as constant parameters, as the paper
does. A barrier whose input never appears up to ``max_order`` derivatives, or whose
disturbance appears before its input (no robust HOCBF exists), is an error.

Naming: the human authority is ``alpha``; class-K functions are ``class_k``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as cs
import numpy as np

from .errors import BarrierError
from .system import AugmentedSystem


@dataclass(frozen=True)
class ClassK:
    """An extended class-K function: smooth, class_k(0) = 0 and strictly increasing.

    ``fn`` maps an SX scalar to an SX scalar. Use :meth:`linear` (the default) or
    :meth:`linear_cubic`, or give any smooth function; :meth:`validate` checks it.
    """

    name: str
    fn: Callable[[cs.SX], cs.SX]
    gains: tuple[float, ...] = ()

    @staticmethod
    def linear(k: float) -> "ClassK":
        """class_k(s) = k s."""
        return ClassK("linear", lambda s: k * s, (float(k),))

    @staticmethod
    def linear_cubic(k1: float, k3: float) -> "ClassK":
        """class_k(s) = k1 s + k3 s^3."""
        return ClassK("linear_cubic", lambda s: k1 * s + k3 * s**3, (float(k1), float(k3)))

    def __call__(self, s: cs.SX) -> cs.SX:
        return self.fn(s)

    def validate(self, owner: str) -> None:
        """Check class_k(0) = 0 and a positive slope on [-10, 10]; raise :class:`BarrierError`."""
        s = cs.SX.sym("s")
        try:
            expr = self.fn(s)
            ok = isinstance(expr, cs.SX) and expr.shape == (1, 1) and cs.depends_on(expr, s)
            fun = cs.Function("k", [s], [expr, cs.gradient(expr, s)]) if ok else None
        except Exception:  # a user function that is not expressible in SX
            ok = False
        if not ok:
            raise BarrierError(
                f"{owner}: class-K function {self.name!r} must map an SX scalar s to an SX expression of s "
                "(use casadi operations, not float() or numpy)"
            )
        grid = np.linspace(-10.0, 10.0, 201)
        value0 = float(fun(0.0)[0])
        slopes = np.array([float(fun(v)[1]) for v in grid])
        if abs(value0) > 1e-12:
            raise BarrierError(f"{owner}: class-K function {self.name!r} has class_k(0) = {value0:g}; it must be 0")
        if not np.all(np.isfinite(slopes)) or np.any(slopes < 0) or np.all(slopes == 0):
            raise BarrierError(
                f"{owner}: class-K function {self.name!r} is not increasing on [-10, 10] (min slope {slopes.min():g}); "
                "use an increasing function such as ClassK.linear(k) with k > 0"
            )


@dataclass(frozen=True, kw_only=True)
class Barrier:
    """Declaration of a barrier h(x) >= 0.

    ``class_k``: one :class:`ClassK` used at every order, or a tuple with one per
    order (its length must equal the relative degree). ``hard`` barriers are
    reported as violated when their slack is non-zero; ``slack_weight`` is rho of (24).
    """

    name: str
    h: Callable[[AugmentedSystem], cs.SX]
    class_k: ClassK | tuple[ClassK, ...] = field(default_factory=lambda: ClassK.linear(1.0))
    hard: bool = True
    slack_weight: float = 1e6
    max_order: int = 4

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier() and self.name.isascii()):
            raise BarrierError(f"barrier name {self.name!r} must be an ASCII identifier (it names C symbols), e.g. 'obs0'")
        if not callable(self.h):
            raise BarrierError(f"barrier {self.name!r}: h must be a function of the system returning an SX scalar, got {self.h!r}")
        ks = self.class_k if isinstance(self.class_k, tuple) else (self.class_k,)
        if not ks or not all(isinstance(k, ClassK) for k in ks):
            raise BarrierError(f"barrier {self.name!r}: class_k must be a ClassK or a non-empty tuple of ClassK, got {self.class_k!r}")
        for k in ks:
            k.validate(f"barrier {self.name!r}")
        if not (isinstance(self.slack_weight, (int, float)) and math.isfinite(self.slack_weight) and self.slack_weight > 0):
            raise BarrierError(f"barrier {self.name!r}: slack_weight = {self.slack_weight!r}; it must be a finite number > 0")
        if not (isinstance(self.max_order, int) and 1 <= self.max_order <= 8):
            raise BarrierError(f"barrier {self.name!r}: max_order = {self.max_order!r}; it must be an integer in [1, 8]")

    def class_k_at(self, i: int) -> ClassK:
        """Class-K function of order i (0-based)."""
        if isinstance(self.class_k, tuple):
            if i >= len(self.class_k):
                raise BarrierError(
                    f"barrier {self.name!r}: the input does not appear in psi_0..psi_{i}, so the relative degree exceeds "
                    f"the {len(self.class_k)} class-K function(s) given; give one per order"
                )
            return self.class_k[i]
        return self.class_k


@dataclass(frozen=True)
class DerivedBarrier:
    """The HOCBF row of one barrier; every field is an SX expression of the system's symbols.

    ``Lf_h[k-1]`` = Lf^k h for k = 1..r; ``LgLf_h`` = Lg Lf^{r-1} h (1, nu);
    ``LdLf_h`` = Ld Lf^{r-1} h (1, n); ``psi`` = (psi_0, .., psi_{r-1});
    ``a`` (1, nu), ``b``, ``delta`` as in the module docstring (delta uses the symbol ``tau_h_max``).
    """

    barrier: Barrier
    relative_degree: int
    h: cs.SX
    psi: tuple
    Lf_h: tuple
    LgLf_h: cs.SX
    LdLf_h: cs.SX
    a: cs.SX
    b: cs.SX
    delta: cs.SX

    @property
    def name(self) -> str:
        return self.barrier.name


def _lie(expr: cs.SX, sys: AugmentedSystem, field_: cs.SX) -> cs.SX:
    return cs.jacobian(expr, sys.x) @ field_


def _enters(row: cs.SX, var: cs.SX) -> bool:
    """Does ``var`` appear structurally in ``row @ var``?"""
    return bool(cs.depends_on(row @ var, var))


def derive(barrier: Barrier, sys: AugmentedSystem, tau_h_max: cs.SX) -> DerivedBarrier:
    """Relative degree, HOCBF chain and the robust row of ``barrier`` (see module docstring)."""
    name = barrier.name
    try:
        h = barrier.h(sys)
    except Exception as exc:
        raise BarrierError(f"barrier {name!r}: evaluating h(system) failed: {exc}") from exc
    if not isinstance(h, cs.SX) or h.shape != (1, 1):
        shape = getattr(h, "shape", type(h).__name__)
        raise BarrierError(f"barrier {name!r}: h must be a scalar casadi.SX expression of system.x, got {shape}")
    if not cs.depends_on(h, sys.x):
        raise BarrierError(f"barrier {name!r}: h does not depend on the state x; it cannot be a barrier")
    others = (
        (sys.u, "the input u"),
        (sys.tau_h, "the human torque tau_h"),
        (cs.vertcat(sys.alpha, sys.c_task, sys.f_int), "a time-varying parameter (alpha, c_task or f_int)"),
    )
    for sym, label in others:
        if cs.depends_on(h, sym):
            raise BarrierError(f"barrier {name!r}: h must be a function of the state only, but it depends on {label}")

    psi = [h]
    for i in range(barrier.max_order):
        Lg = _lie(psi[-1], sys, sys.g)
        if _enters(Lg, sys.u):
            r = i + 1
            break
        if _enters(_lie(psi[-1], sys, sys.D), sys.tau_h):
            raise BarrierError(
                f"barrier {name!r}: the human torque enters derivative {i + 1} of h before the input does; "
                "no robust HOCBF row exists for this barrier"
            )
        psi.append(_lie(psi[-1], sys, sys.f) + barrier.class_k_at(i)(psi[-1]))
    else:
        raise BarrierError(
            f"barrier {name!r}: the input u does not appear in the first {barrier.max_order} time derivatives of h; "
            "check that h depends on states the input drives, or raise max_order"
        )
    if isinstance(barrier.class_k, tuple) and len(barrier.class_k) != r:
        raise BarrierError(
            f"barrier {name!r} has relative degree {r} but {len(barrier.class_k)} class-K functions were given; give {r}"
        )

    last = psi[-1]
    Lf_psi, Lg_psi, Ld_psi = (_lie(last, sys, v) for v in (sys.f, sys.g, sys.D))
    delta = cs.norm_2(Ld_psi) * tau_h_max
    a = -Lg_psi
    b = Lf_psi + barrier.class_k_at(r - 1)(last) - delta

    lf = [h]
    for _ in range(r):
        lf.append(_lie(lf[-1], sys, sys.f))
    return DerivedBarrier(
        barrier=barrier,
        relative_degree=r,
        h=h,
        psi=tuple(psi),
        Lf_h=tuple(lf[1:]),
        LgLf_h=_lie(lf[r - 1], sys, sys.g),
        LdLf_h=_lie(lf[r - 1], sys, sys.D),
        a=a,
        b=b,
        delta=delta,
    )


# ----------------------------------------------------------------------------
# the paper's barriers (12)-(14)


def obstacle_barrier(name: str, center_m, d_safe_m: float, class_k, *, slack_weight: float) -> Barrier:
    """(12): h_obs = ||p(q) - p_obs||^2 - d_safe^2 (relative degree 2, hard)."""
    cx, cy = (float(c) for c in center_m)

    def h(sys: AugmentedSystem) -> cs.SX:
        p = sys.robot.end_effector(sys.q)
        return cs.sumsqr(p[:2] - cs.vertcat(cx, cy)) - d_safe_m**2

    return Barrier(name=name, h=h, class_k=class_k, hard=True, slack_weight=slack_weight)


def velocity_barrier(v_max_rad_s: float, class_k, *, slack_weight: float, name: str = "v") -> Barrier:
    """(13): h_v = v_max^2 - ||qd||^2 (relative degree 1, hard)."""
    return Barrier(name=name, h=lambda sys: v_max_rad_s**2 - cs.sumsqr(sys.qd), class_k=class_k, hard=True, slack_weight=slack_weight)


def attention_barrier(A_min: float, class_k, *, slack_weight: float, name: str = "A") -> Barrier:
    """(14): h_A = A - A_min (relative degree 1, soft)."""
    return Barrier(name=name, h=lambda sys: sys.A - A_min, class_k=class_k, hard=False, slack_weight=slack_weight)
