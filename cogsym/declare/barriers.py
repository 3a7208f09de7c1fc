"""Barrier declarations: h(x) >= 0, its class-K functions, hard or soft (Section 3.1).

A :class:`Barrier` declares ``h(x)`` (a scalar SX expression built from an
:class:`~cogsym.declare.system.AugmentedSystem`), its class-K functions, whether it
is hard or soft, its slack weight rho of (24) and its ``kind`` (what it guards:
``"obstacle"``, ``"velocity"``, ``"attention"`` or any other word), which the
trajectory and the MPC use instead of guessing from names. The high-order robust
CBF row is derived from it by :func:`cogsym.symbolic.hocbf.derive`.

Naming: the human authority is ``alpha``; class-K functions are ``class_k``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as cs
import numpy as np

from cogsym.declare.system import AugmentedSystem
from cogsym.errors import BarrierError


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
        slopes = np.asarray(fun.map(grid.size)(grid.reshape(1, -1))[1]).ravel()  # one call, not 201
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
    #: what the barrier guards ("obstacle", "velocity", "attention", ...): read by the
    #: trajectory (h_obs, h_v, h_A) and the MPC (which tightens obstacles)
    kind: str = "state"
    #: for an obstacle h = ||p - c||^2 - radius^2: its radius (the MPC tightens it)
    radius_m: float | None = None
    #: for an obstacle of an arm in 3-D: the control sphere it keeps clear (trajectories record it,
    #: the replay draws it; :func:`sphere_obstacle_barrier`)
    sphere: ControlSphere | None = None
    #: with ``sphere``: the obstacle's centre (m, world axes), h = ||p_s(q) - center||^2 - radius_m^2 (the hold
    #: rows take its derivatives from the sphere's motion, :meth:`cogsym.declare.robots.Robot.point_motion`)
    center_m: tuple | None = None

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
        if not (isinstance(self.kind, str) and self.kind.isidentifier()):
            raise BarrierError(f"barrier {self.name!r}: kind = {self.kind!r}; it must be a word such as 'obstacle'")
        if self.kind == "obstacle" and not (isinstance(self.radius_m, (int, float)) and self.radius_m > 0):
            raise BarrierError(f"barrier {self.name!r}: an obstacle needs radius_m > 0 (h = ||p - c||^2 - radius^2)")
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


#: the order in which hard rows give way when together they admit no input: the step's
#: lexicographic relaxation (cogsym.control.qp, the C step) keeps the obstacles first, then the joint
#: limits, then the speed bound, then a hard row of any other kind, paying on each level the least
#: slack that the levels before it allow
RELAXATION_ORDER = ("obstacle", "joint_limit", "velocity")
#: the slack coefficient of the level being relaxed, in the QP's scaled variables: a slack s of that
#: level costs (s / LEVEL_WEIGHT)^2 against the inputs' ||u - u_nom||^2, so the least slack is paid
#: first, within LEVEL_WEIGHT^2 of the deviation's cost
LEVEL_WEIGHT = 1e-4
#: added to each relaxation found, relative to 1 + |b_i|: the QP solvers meet a row to ~1e-10 of its
#: scale (clarabel's tolerance), so a row held exactly at the level QP's slack could read as
#: infeasible in the next QP
RELAX_CUSHION = 1e-9


def relaxation_levels(barriers) -> tuple[int, ...]:
    """Each barrier's level in :data:`RELAXATION_ORDER` (0 first kept), numbered 0, 1, .. over the
    levels the model has; -1 for a soft barrier (it has its slack in every QP)."""
    rank = [RELAXATION_ORDER.index(b.kind) if b.kind in RELAXATION_ORDER else len(RELAXATION_ORDER)
            for b in barriers]
    present = sorted({r for r, b in zip(rank, barriers) if b.hard})
    return tuple(present.index(r) if b.hard else -1 for r, b in zip(rank, barriers))


# ----------------------------------------------------------------------------
# the paper's barriers (12)-(14)


def obstacle_barrier(name: str, center_m, d_safe_m: float, class_k, *, slack_weight: float,
                     point: tuple[int, float] | None = None) -> Barrier:
    """(12): h_obs = ||p(q) - p_obs||^2 - d_safe^2 (relative degree 2, hard), for the end effector p, or
    for ``point = (link, fraction)``, the point that far along a planar arm's link (``PlanarArm.link_point``)."""
    cx, cy = (float(c) for c in center_m)

    def h(system: AugmentedSystem) -> cs.SX:
        if point is None:
            p = system.robot.end_effector(system.q)
        else:
            p = system.robot.link_point(system.q, *point)
        return cs.sumsqr(p[:2] - cs.vertcat(cx, cy)) - d_safe_m**2

    return Barrier(name=name, h=h, class_k=class_k, hard=True, slack_weight=slack_weight, kind="obstacle",
                   radius_m=float(d_safe_m))


def velocity_barrier(v_max_rad_s: float, class_k, *, slack_weight: float, name: str = "v") -> Barrier:
    """(13): h_v = v_max^2 - ||qd||^2 (relative degree 1, hard)."""
    return Barrier(name=name, h=lambda system: v_max_rad_s**2 - cs.sumsqr(system.qd), class_k=class_k, hard=True,
                   slack_weight=slack_weight, kind="velocity")


def attention_barrier(A_min: float, class_k, *, slack_weight: float, name: str = "A") -> Barrier:
    """(14): h_A = A - A_min (relative degree 1, soft)."""
    return Barrier(name=name, h=lambda system: system.A - A_min, class_k=class_k, hard=False, slack_weight=slack_weight,
                   kind="attention")


# ----------------------------------------------------------------------------
# barriers of real arms (a robot from a URDF: cogsym.declare.urdf)


@dataclass(frozen=True)
class ControlSphere:
    """A sphere fixed to a link: centre ``offset`` (m, in the link's axes) from the origin of
    link ``frame``, radius ``radius_m``. Obstacles are kept away from every control sphere."""

    name: str
    frame: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier() and self.name.isascii()):
            raise BarrierError(f"control sphere name {self.name!r} must be an ASCII identifier (it names C symbols)")
        offset = tuple(float(v) for v in self.offset)
        if len(offset) != 3 or not all(math.isfinite(v) for v in offset):
            raise BarrierError(f"control sphere {self.name!r}: offset = {self.offset!r}; expected three finite numbers (m)")
        object.__setattr__(self, "offset", offset)
        if not (isinstance(self.radius_m, (int, float)) and math.isfinite(self.radius_m) and self.radius_m >= 0):
            raise BarrierError(f"control sphere {self.name!r}: radius_m = {self.radius_m!r}; expected a number >= 0 m")


def sphere_obstacle_barrier(name: str, sphere: ControlSphere, center_m, radius_m: float, class_k, *,
                            slack_weight: float) -> Barrier:
    """A sphere obstacle of radius R at c against a control sphere s of radius r_s on a link:
    h = ||p_s(q) - c||^2 - (R + r_s)^2 (relative degree 2, hard)."""
    center = np.asarray(center_m, float).reshape(-1)
    if center.size != 3 or not np.all(np.isfinite(center)):
        raise BarrierError(f"barrier {name!r}: an obstacle sphere's centre must be [x, y, z] in metres, got {center_m!r}")
    clearance = float(radius_m) + sphere.radius_m

    def h(system: AugmentedSystem) -> cs.SX:
        p = system.robot.frame_position(sphere.frame, system.q, sphere.offset)
        return cs.sumsqr(p - cs.DM(center)) - clearance**2

    return Barrier(name=name, h=h, class_k=class_k, hard=True, slack_weight=slack_weight, kind="obstacle",
                   radius_m=clearance, sphere=sphere, center_m=tuple(float(c) for c in center))


def joint_limit_barrier(name: str, joint: int, lower: float, upper: float, class_k, *, slack_weight: float) -> Barrier:
    """Joint ``joint`` within [lower, upper]: h = (upper - q_j)(q_j - lower) (relative degree 2, hard),
    positive inside the range and zero at either end."""
    if not (math.isfinite(lower) and math.isfinite(upper) and lower < upper):
        raise BarrierError(f"barrier {name!r}: joint limits [{lower}, {upper}] must be finite with lower < upper")
    return Barrier(name=name, h=lambda system: (upper - system.q[joint]) * (system.q[joint] - lower), class_k=class_k,
                   hard=True, slack_weight=slack_weight, kind="joint_limit")


def joint_speed_barrier(v_max_rad_s, class_k, *, slack_weight: float, name: str = "v") -> Barrier:
    """Every joint below its own speed limit v_j, as one row: h_v = 1 - sum_j (qd_j / v_j)^2
    (relative degree 1, hard). The ellipsoid lies inside the box |qd_j| <= v_j; with every
    v_j equal to v_max it is (13) divided by v_max^2."""
    v = np.asarray(v_max_rad_s, float).reshape(-1)
    if not np.all(np.isfinite(v) & (v > 0)):
        raise BarrierError(f"barrier {name!r}: joint speed limits {list(v)} must be finite and > 0 rad/s")
    w = cs.DM(1.0 / v**2)
    return Barrier(name=name, h=lambda system: 1.0 - cs.dot(w, system.qd**2), class_k=class_k, hard=True,
                   slack_weight=slack_weight, kind="velocity")
