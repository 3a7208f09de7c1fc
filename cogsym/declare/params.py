"""Frozen, validated parameters: Table 1 of the paper plus every value it leaves open.

Each section is a keyword-only frozen dataclass. A field's metadata carries its
rule (``check``) and a one-line statement of what is allowed (``allowed``);
``__post_init__`` coerces lists to tuples and ints to floats, then checks every
field and every cross-field rule, raising :class:`~cogsym.errors.ParameterError`
that names ``section.field``, the value found and what is allowed.

Values that the paper does not give are marked ``ASSUMPTION`` next to the field;
the documentation's assumptions page (docs/assumptions.md) is generated from those comments.

:class:`Params` groups the sections and loads from TOML::

    [arm]
    masses_kg = [1.0, 0.5]
    [safety]
    A_min = 0.45

An unknown section or key is an error listing the valid ones.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cogsym.errors import ParameterError

# ----------------------------------------------------------------------------
# field rules


def _positive(v: float) -> bool:
    return math.isfinite(v) and v > 0.0


def _nonneg(v: float) -> bool:
    return math.isfinite(v) and v >= 0.0


def _unit_closed(v: float) -> bool:
    return 0.0 <= v <= 1.0


def _unit_open(v: float) -> bool:
    return 0.0 < v < 1.0


def param(default: Any, check: Callable[[Any], bool] | None, allowed: str, *, kind: str = "float",
          why_not: Callable[[Any], str | None] | None = None):
    """A dataclass field with a validation rule stored in its metadata: ``check(value)`` after the
    value is coerced to ``kind`` ("float", "vec", "str", "bool", "int", "int?" (an int or None),
    "vec?" (a list of numbers or None), "strs" (a list of strings), "count_or_ints" (an int, or a list
    of ints as a tuple), "table" (a TOML table, as a dict)); ``allowed`` says in words what passes.
    For a list, ``why_not(entry)`` says why one entry is refused (None: it is not), so that the error
    names the entry."""
    kw = {"default_factory": lambda: default} if isinstance(default, (list, dict)) else {"default": default}
    return field(metadata={"check": check, "allowed": allowed, "kind": kind, "why_not": why_not}, **kw)


def _num(default: float, check=None, allowed: str = "a finite number"):
    return param(default, check, allowed, kind="float")


def _vec(default: tuple, check=None, allowed: str = "a list of finite numbers"):
    return param(default, check, allowed, kind="vec")


def _str(default: str, choices: tuple[str, ...]):
    return param(default, lambda v: v in choices, "one of " + ", ".join(repr(c) for c in choices), kind="str")


def _bool(default: bool):
    return param(default, None, "true or false", kind="bool")


def _coerce(section: str, f: dataclasses.Field, value: Any) -> Any:
    """Convert a TOML/Python value to the field's kind or raise naming the field."""
    kind = f.metadata.get("kind", "float")
    where = f"{section}.{f.name}"
    if kind == "bool":
        if not isinstance(value, bool):
            raise ParameterError(f"{where} = {value!r}: expected true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ParameterError(f"{where} = {value!r}: expected a string, {f.metadata['allowed']}")
        return value
    if kind in ("int", "int?"):
        if value is None and kind == "int?":
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{where} = {value!r}: expected {f.metadata['allowed']}")
        return value
    if kind == "table":
        if not isinstance(value, Mapping):
            raise ParameterError(f"{where} = {value!r}: expected {f.metadata['allowed']}")
        return dict(value)
    if kind == "count_or_ints":
        items = value if isinstance(value, (list, tuple)) else [value]
        if any(isinstance(v, bool) or not isinstance(v, int) for v in items):
            raise ParameterError(f"{where} = {value!r}: expected {f.metadata['allowed']}")
        return tuple(value) if isinstance(value, (list, tuple)) else value
    if kind == "vec?" and value is None:
        return None
    if kind == "strs":
        if not isinstance(value, (list, tuple)):
            raise ParameterError(f"{where} = {value!r}: expected a list (write [{value!r}] for one value)")
        if not all(isinstance(v, str) for v in value):
            raise ParameterError(f"{where} = {value!r}: every entry must be a string, {f.metadata['allowed']}")
        return tuple(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{where} = {value!r}: expected a number")
        value = float(value)
        if math.isnan(value):
            raise ParameterError(f"{where} = nan: expected a number")
        return value
    # vectors (possibly nested once, e.g. a list of obstacle centres)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        raise ParameterError(f"{where} = {value!r}: expected a list, {f.metadata['allowed']}")

    def conv(v):
        if isinstance(v, (list, tuple)):
            return tuple(conv(e) for e in v)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(float(v)):
            raise ParameterError(f"{where} = {value!r}: every entry must be a number")
        return float(v)

    return conv(value)


class Section:
    """Mixin: coercion and validation of a frozen keyword-only dataclass."""

    _section: str = ""
    #: what an unknown key is called in the error ("unknown parameter arm.mass")
    _what: str = "parameter"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = _coerce(self._section, f, getattr(self, f.name))
            object.__setattr__(self, f.name, value)
            check = f.metadata.get("check")
            if check is not None and not _safe_check(check, value):
                where, why_not = f"{self._section}.{f.name} = {_plain(value)!r}", f.metadata.get("why_not")
                for entry in value if why_not is not None and isinstance(value, tuple) else ():
                    if (why := why_not(entry)) is not None:
                        raise ParameterError(f"{where}: {_plain(entry)!r} is not allowed: {why}")
                raise ParameterError(f"{where} is not allowed: expected {f.metadata['allowed']}")
        self._check_cross()

    @classmethod
    def from_table(cls, table: Mapping[str, Any], base: "Section | None" = None) -> "Section":
        """The section from a TOML table (``base``'s values, or the defaults, for the keys it does
        not give); an unknown key is an error listing the valid ones."""
        where = cls._section
        if not isinstance(table, Mapping):
            raise ParameterError(f"[{where}] must be a table of key = value pairs, got {table!r}")
        valid = [f.name for f in dataclasses.fields(cls)]
        for key in table:
            if key not in valid:
                raise ParameterError(f"unknown {cls._what} {where}.{key}: valid keys of [{where}] are {', '.join(valid)}")
        return dataclasses.replace(base, **dict(table)) if base is not None else cls(**dict(table))

    def _check_cross(self) -> None:
        """Rules that involve more than one field; override in sections."""

    def _fail(self, name: str, msg: str) -> None:
        raise ParameterError(f"{self._section}.{name} = {_plain(getattr(self, name))!r} is not allowed: {msg}")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _safe_check(check, value) -> bool:
    try:
        return bool(check(value))
    except (TypeError, ValueError):
        return False


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(e) for e in v]
    return v


def nonempty_all(pred):
    """The rule of a list field: at least one entry, and ``pred`` of every entry."""
    return lambda vs: len(vs) > 0 and all(pred(v) for v in vs)


def _finite_all(vs) -> bool:
    return all(math.isfinite(v) for v in vs)


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML parameter file; a missing, unreadable or invalid file is a
    ParameterError naming it."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"parameter file {path} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"parameter file {path} is not valid TOML: {exc}") from None
    except OSError as exc:
        raise ParameterError(f"parameter file {path} cannot be read: {exc.strerror or exc}") from None


# ----------------------------------------------------------------------------
# sane ranges

#: a human arm exerts at most a few hundred N m; 1e4 N m leaves room for any scaled
#: study while rejecting values whose squares overflow in the robust margins
TAU_H_LIMIT = 1e4
#: the largest joint-speed bound accepted (rad/s)
V_MAX_LIMIT = 1e3


def check_tau_h_max(v: float) -> str | None:
    """Why ``v`` is not a usable human-torque bound, or None (shared by safety.tau_h_max_Nm
    and the per-run --tau-h-max)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return "expected a finite number of N m"
    if not 0.0 <= v <= TAU_H_LIMIT:
        return f"expected a number in [0, {TAU_H_LIMIT:g}] N m (a human arm exerts at most a few hundred)"
    return None


def sampled_loop_radius(Kp: float, Kd: float, dt: float) -> float:
    """Spectral radius of the computed-torque error dynamics e'' = -Kp e - Kd e' when the
    input is held over dt (zero-order hold): e_{k+1} = (Phi - Gamma K) e_k with
    Phi = [[1, dt], [0, 1]], Gamma = [dt^2/2, dt], K = [Kp, Kd]. Below 1 the sampled loop
    converges on the exact model; at or above 1 it diverges whatever the barriers do."""
    a11, a12 = 1.0 - 0.5 * dt * dt * Kp, dt - 0.5 * dt * dt * Kd
    a21, a22 = -dt * Kp, 1.0 - dt * Kd
    tr, det = a11 + a22, a11 * a22 - a12 * a21
    disc = tr * tr / 4.0 - det
    if disc >= 0.0:
        r = math.sqrt(disc)
        return max(abs(tr / 2.0 + r), abs(tr / 2.0 - r))
    return math.sqrt(det)


def largest_stable_dt(Kp: float, Kd: float) -> float:
    """The largest dt (to 0.1%) below which :func:`sampled_loop_radius` stays under 1."""
    lo, hi = 0.0, 1e-6
    while hi < 10.0 and sampled_loop_radius(Kp, Kd, hi) < 1.0:
        lo, hi = hi, hi * 1.25
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if sampled_loop_radius(Kp, Kd, mid) < 1.0 else (lo, mid)
    return lo


# ----------------------------------------------------------------------------
# sections


@dataclass(frozen=True, kw_only=True)
class ArmParams(Section):
    """The planar serial arm (Table 1: m1, m2, l1, l2, g)."""

    _section = "arm"
    masses_kg: tuple = _vec((1.0, 0.5), nonempty_all(lambda v: v > 0 and math.isfinite(v)), "a list of masses > 0 kg")
    lengths_m: tuple = _vec((1.0, 0.7), nonempty_all(lambda v: v > 0 and math.isfinite(v)), "a list of lengths > 0 m")
    gravity_m_s2: float = _num(9.81, lambda v: v >= 0 and math.isfinite(v), "a finite number >= 0")
    # ASSUMPTION: Table 1 gives only masses and lengths. "point": each mass sits
    # at the distal end of its link (no rotational inertia); "rod": uniform rods
    # with the centre of mass at mid-length and inertia m l^2 / 12.
    mass_model: str = _str("point", ("point", "rod"))
    # ASSUMPTION: no motor limits by default (Table 1 gives none). Each joint's limit on the torque its
    # motor applies, (1 - alpha) tau_r, as a URDF's <limit effort> (empty: none)
    effort_Nm: tuple = _vec((), lambda v: all(e > 0 for e in v), "a list of motor limits > 0 N m, one per joint (or [])")
    # each joint's range [lower, upper] in rad (-inf, inf: none), kept by a joint-limit barrier of its own
    # (empty, the default: none, as in the paper)
    joint_limits_rad: tuple = _vec((),
                                   lambda vs: all(len(v) == 2 and v[0] < v[1] for v in vs),
                                   "a list of [lower, upper] per joint with lower < upper (-inf, inf for none), or []")

    def _check_cross(self) -> None:
        if len(self.masses_kg) != len(self.lengths_m):
            self._fail("lengths_m", f"needs one length per mass ({len(self.masses_kg)} masses given)")
        if self.effort_Nm and len(self.effort_Nm) != len(self.masses_kg):
            self._fail("effort_Nm", f"needs one motor limit per joint ({len(self.masses_kg)}), or none")
        if self.joint_limits_rad and len(self.joint_limits_rad) != len(self.masses_kg):
            self._fail("joint_limits_rad", f"needs one [lower, upper] per joint ({len(self.masses_kg)}), or none")


@dataclass(frozen=True, kw_only=True)
class SafetyParams(Section):
    """The three barriers (12)-(14) and the human-torque bound (Table 1)."""

    _section = "safety"
    # Any number of circular obstacles, each [x, y] in metres; Table 1 has one. An arm that
    # moves in 3-D (a URDF model) takes spheres [x, y, z] of radius d_safe_m instead.
    obstacles_m: tuple = _vec(
        ((1.2, 0.3),),
        lambda vs: len({len(c) for c in vs}) <= 1 and all(len(c) in (2, 3) and _finite_all(c) for c in vs),
        "a list of obstacle centres in metres, all [x, y] or all [x, y, z] (may be empty)",
    )
    d_safe_m: float = _num(0.3, lambda v: v > 0 and math.isfinite(v), "a finite number > 0 m")
    # ASSUMPTION: the paper keeps the end effector out of the obstacle; a planar arm's links are kept out
    # too ("links": each joint after the base and the midpoint of each link after the first get an
    # obstacle row of their own), so that no link passes through an obstacle, which the stretched arm
    # would otherwise do with its end effector on the obstacle's far side, where the rows conflict
    # (cogsym envelope); "end_effector" is the paper's rows alone
    obstacle_points: str = _str("links", ("links", "end_effector"))
    # 1e3 rad/s (~9,500 rpm) is beyond any arm joint; larger values only overflow v_max^2
    v_max_rad_s: float = _num(4.0, lambda v: 0 < v <= V_MAX_LIMIT, f"a number in (0, {V_MAX_LIMIT:g}] rad/s")
    A_min: float = _num(0.4, _unit_open, "a number in (0, 1)")
    tau_h_max_Nm: float = _num(1.0, lambda v: check_tau_h_max(v) is None, f"a number in [0, {TAU_H_LIMIT:g}] N m")
    # "given": tau_h_max_Nm is the human's bound of a run that gives none (--tau-h-max); "envelope": such a
    # run takes the envelope's bound (cogsym envelope) rounded down to two digits, so that it lies inside,
    # and tau_h_max_Nm where no bound is inside. An arm from a URDF takes "envelope" unless tau_h_max_Nm is set.
    tau_h_max_rule: str = _str("given", ("given", "envelope"))
    # The paper's robust rows cover the human torque in continuous time, at the sample; with this on, every
    # hard row also covers the zero-order hold of dt (cogsym.symbolic.hold_rows: the speed barriers by their
    # end-of-hold row, the position rows by psi'' at the sample). On by default on every arm; false gives
    # the paper's rows alone (docs/guides/margins.md).
    sampled_data_margin: bool = _bool(True)
    # ASSUMPTION: the speed barriers' exact-hold row expands the hold's mean acceleration to this order in
    # dt: 3 with the snap's term (its coefficients at the sample), 2 without it. The snap's coefficients are
    # second derivatives of M and the bias, many times the rest of a 7-joint arm's step, and at 1 kHz the
    # term is dt^2 / 6 times the snap: URDF arms take 2 (cogsym.declare.derive), the planar arms at 100 Hz 3
    # (tests/test_hold_rows.py holds both against dense integration)
    hold_taylor_order: int = param(3, lambda v: v in (2, 3), "2 or 3", kind="int")
    # Where control.tau_r_max_Nm bounds the robot's torque. "scaled" (the paper's, (15)): on tau_r, so the
    # motor applies at most (1 - alpha) tau_r_max_Nm and a human-dominant alpha weakens the safety filter
    # itself. "full": on the torque the motor applies, (1 - alpha) tau_r, as a URDF's effort limit already
    # is, so the filter's correction keeps the whole of it at every alpha (Model.tau_r_max)
    correction_authority: str = _str("scaled", ("scaled", "full"))


def tau_r_bound(params: "Params", motors, alpha: float) -> np.ndarray:
    """Each joint's bound on tau_r (N m; inf: none) at authority ``alpha``, for motor limits ``motors`` (e_j, inf:
    none). The motor applies (1 - alpha) tau_r (eqs. (6)-(9)), so e_j bounds that product: e_j / (1 - alpha).
    ``control.tau_r_max_Nm`` = T bounds tau_r itself with ``safety.correction_authority = "scaled"`` (the
    paper's: min(T, e_j / (1 - alpha))), and the applied torque with "full" (min(T, e_j) / (1 - alpha))."""
    cap = params.control.tau_r_max_Nm
    motors = np.asarray(motors, float)
    if params.safety.correction_authority == "full":
        return np.minimum(cap, motors) / (1.0 - alpha)
    return np.minimum(cap, motors / (1.0 - alpha))


def mass_corners(n: int, r: float) -> list[tuple[float, ...]]:
    """Every corner of the box [1 - r, 1 + r]^n of link-mass factors that ``uncertainty.masses_rel
    = r`` declares for an n-link arm."""
    return [tuple(c) for c in itertools.product((1.0 - r, 1.0 + r), repeat=n)]


#: the largest relative mass error accepted: the uncertainty margin scales with r / (1 - r)
MASSES_REL_LIMIT = 0.5


@dataclass(frozen=True, kw_only=True)
class UncertaintyParams(Section):
    """How wrong the controller's model may be (cogsym.symbolic.margins).

    ``masses_rel = r``: every link mass of the true arm is anywhere in [1 - r, 1 + r]
    times the model's (each link independently; its inertia scales with it). The rows
    get a margin that holds for every arm in that box. 0 is the paper's assumption (an
    exact model)."""

    _section = "uncertainty"
    masses_rel: float = _num(0.0, lambda v: 0.0 <= v < MASSES_REL_LIMIT,
                             f"a number in [0, {MASSES_REL_LIMIT:g}) (0: the model is exact)")


@dataclass(frozen=True, kw_only=True)
class CognitiveParams(Section):
    """Attention (2) and trust (3) dynamics (Table 1)."""

    _section = "cognitive"
    lambda0: float = _num(0.1, _positive, "a finite number > 0")
    mu: float = _num(0.05, _positive, "a finite number > 0")
    gamma: float = _num(0.15, _nonneg, "a finite number >= 0")
    beta1: float = _num(0.2, _positive, "a finite number > 0")
    beta2: float = _num(0.3, _positive, "a finite number > 0")
    beta3: float = _num(0.5, _positive, "a finite number > 0")
    T_base: float = _num(0.3, _unit_closed, "a number in [0, 1]")
    A_d: float = _num(0.85, _unit_closed, "a number in [0, 1]")
    T_d: float = _num(0.8, _unit_closed, "a number in [0, 1]")


@dataclass(frozen=True, kw_only=True)
class AuthorityParams(Section):
    """Authority allocation (25)-(31) and the intervention thresholds (Table 1)."""

    _section = "authority"
    A0: float = _num(0.6, _unit_closed, "a number in [0, 1]")
    T0: float = _num(0.5, _unit_closed, "a number in [0, 1]")
    k_A: float = _num(10.0, _positive, "a finite number > 0")
    k_T: float = _num(10.0, _positive, "a finite number > 0")
    k_a: float = _num(1.0, _positive, "a finite number > 0")
    # Table 1 calls this k_i; it is the trust sensitivity k_t of (26).
    k_t: float = _num(2.0, _positive, "a finite number > 0")
    k_alpha: float = _num(3.0, _positive, "a finite number > 0")
    eps: float = _num(0.15, lambda v: 0 < v < 0.5, "a number in (0, 0.5)")
    P1: float = _num(0.7, _unit_open, "a number in (0, 1)")
    P2: float = _num(0.5, _unit_open, "a number in (0, 1)")
    # Remark 12: P_i(t) = P_i0 + k_pi C(t); off by default as in the paper's study.
    adaptive_thresholds: bool = _bool(False)
    k_p1: float = _num(0.1, _nonneg, "a finite number >= 0")
    k_p2: float = _num(0.1, _nonneg, "a finite number >= 0")
    # ASSUMPTION: the fixed-weight baseline's constant authority (not given).
    fixed_alpha: float = _num(0.5, _unit_open, "a number in (0, 1)")

    def _check_cross(self) -> None:
        if not self.P2 < self.P1:
            self._fail("P2", f"must be below authority.P1 = {self.P1} (0 < P2 < P1 < 1)")
        if self.adaptive_thresholds and not self.P2 + self.k_p2 < self.P1 + self.k_p1 < 1.0:
            self._fail("k_p1", "with adaptive thresholds P2 + k_p2 < P1 + k_p1 < 1 must hold (at C = 1)")
        if not self.eps <= self.fixed_alpha <= 1.0 - self.eps:
            self._fail("fixed_alpha", f"must lie in [eps, 1 - eps] = [{self.eps}, {1 - self.eps}]")


@dataclass(frozen=True, kw_only=True)
class RegulatorParams(Section):
    """The piecewise cognitive regulator (16) (Table 1 gives k1..k4)."""

    _section = "regulator"
    k1: float = _num(1.1, _nonneg, "a finite number >= 0")
    k2: float = _num(1.0, _nonneg, "a finite number >= 0")
    k3: float = _num(1.0, _nonneg, "a finite number >= 0")
    k4: float = _num(0.2, _nonneg, "a finite number >= 0")
    # ASSUMPTION: the paper gives no values for R_recov, F_fatig and D_distb.
    R_recov: float = _num(0.1, _nonneg, "a finite number >= 0")
    F_fatig: float = _num(0.02, _nonneg, "a finite number >= 0")
    D_distb: float = _num(0.01, _nonneg, "a finite number >= 0")


@dataclass(frozen=True, kw_only=True)
class ControlParams(Section):
    """Gains the paper leaves open: computed torque (17), class-K gains, slack weights (24)."""

    _section = "control"
    # ASSUMPTION: K_p = 100, K_d = 20 (critically damped error dynamics, 10 rad/s).
    Kp: float = _num(100.0, _positive, "a finite number > 0")
    Kd: float = _num(20.0, _positive, "a finite number > 0")
    # ASSUMPTION: linear class-K gains alpha_i(h) = k h for every barrier. The obstacle's second gain,
    # 20, sets how fast psi_1 = hdot + k1 h may fall, which must leave room for the speed row's braking
    # at the speed bound (a smaller one makes the two rows conflict there: cogsym envelope)
    class_k_obs: tuple = _vec((5.0, 20.0), lambda v: len(v) == 2 and nonempty_all(_positive)(v), "two gains > 0 [k1, k2]")
    class_k_v: float = _num(5.0, _positive, "a finite number > 0")
    class_k_A: float = _num(1.0, _positive, "a finite number > 0")
    # ASSUMPTION: the joint-limit barriers of a URDF arm (not in the paper) use the obstacle's gains
    class_k_joint: tuple = _vec((5.0, 5.0), lambda v: len(v) == 2 and nonempty_all(_positive)(v), "two gains > 0 [k1, k2]")
    # ASSUMPTION: rho_obs >> rho_v >> rho_A with a factor 100 between them.
    rho_obs: float = _num(1e6, _positive, "a finite number > 0")
    rho_v: float = _num(1e4, _positive, "a finite number > 0")
    rho_A: float = _num(1e2, _positive, "a finite number > 0")
    # ASSUMPTION: no torque limits by default (the set T of (15) is not given).
    tau_r_max_Nm: float = _num(math.inf, lambda v: v > 0, "a number > 0 N m (inf for no limit)")
    slack_penalty: str = _str("quadratic", ("quadratic", "linear"))
    # the QP's cost on the torques: "torque", the paper's ||tau_r - tau_nom||^2; "inertia",
    # sum_j w_j (tau_r,j - tau_nom,j)^2 with w_j = min_k M_kk / M_jj at the robot's reference
    # posture, a diagonal approximation of Gauss's acceleration metric (tau' M^-1 tau), scaled so that no torque
    # costs more than in the paper's metric (cogsym.symbolic.model.Model.qp_weights)
    qp_metric: str = _str("torque", ("torque", "inertia"))

    def _check_cross(self) -> None:
        if not (self.rho_obs > self.rho_v > self.rho_A):
            self._fail("rho_v", f"slack weights must satisfy rho_obs > rho_v > rho_A (got {self.rho_obs}, {self.rho_v}, {self.rho_A})")


@dataclass(frozen=True, kw_only=True)
class SimParams(Section):
    """Sampling and horizon (Table 1)."""

    _section = "sim"
    dt_s: float = _num(0.01, lambda v: 0 < v <= 1.0, "a number in (0, 1] s")
    T_total_s: float = _num(30.0, lambda v: 0 < v < 1e6, "a number > 0 s")
    # the plant integrates each hold with this many RK4 sub-steps, and every barrier's
    # minimum over them is logged (h_substep_min): the safety check between samples
    substeps: float = _num(10.0, lambda v: 1 <= v <= 1000 and v == int(v), "an integer in [1, 1000]")

    def _check_cross(self) -> None:
        if self.T_total_s < self.dt_s:
            self._fail("T_total_s", f"must be at least one sample, sim.dt_s = {self.dt_s} s")


# ASSUMPTION: the paper names the disturbance windows (8-10 s, 18-20 s) and the fault time (15 s)
# but not the signals' sizes, the reference circle nor the initial cognitive state: every other
# value of [scenario] is cogsym's choice, made once before the results were seen
@dataclass(frozen=True, kw_only=True)
class ScenarioParams(Section):
    """The simulated study of Section 4: signals, reference and initial conditions.

    All of these are ASSUMPTIONS: the paper names the disturbance windows (8-10 s,
    18-20 s) and the fault time (15 s) but not the signals' sizes, the reference
    circle, nor the initial cognitive state.
    """

    _section = "scenario"
    disturbance_windows_s: tuple = _vec(
        ((8.0, 10.0), (18.0, 20.0)),
        lambda vs: all(len(w) == 2 and 0 <= w[0] < w[1] for w in vs),
        "a list of [start, end] windows in seconds with start < end",
    )
    fault_start_s: float = _num(15.0, _nonneg, "a finite number >= 0 s")
    # task complexity C(t): base level, and its level inside a disturbance window / after a fault
    c_task_base: float = _num(0.3, _unit_closed, "a number in [0, 1]")
    c_task_disturbed: float = _num(1.0, _unit_closed, "a number in [0, 1]")
    # composite disturbance F_int(t) inside a window / after the fault
    f_int_disturbance: float = _num(1.0, _nonneg, "a finite number >= 0")
    f_int_fault: float = _num(1.0, _nonneg, "a finite number >= 0")
    # "circle": the task-space circle p_d(t) = c + r [cos(phi0 + w t) e1 + sin(phi0 + w t) e2] mapped to
    # joint space by inverse kinematics (cogsym.sim.references); "joint": a joint-space sine about
    # the robot's home posture, q_d = q_home + a sin(w t) on every joint, w = 2 pi / ref_period_s
    reference: str = _str("circle", ("circle", "joint"))
    # the circle's centre: [x, y] for a planar arm, [x, y, z] for an arm in 3-D
    ref_center_m: tuple = _vec((0.8, 0.2), lambda v: len(v) in (2, 3), "an [x, y] or [x, y, z] centre in metres")
    # the normal of the circle's plane (3-D arms); e1, e2 are the plane's axes (cogsym.sim.references.plane_axes):
    # for the default z, e1 = x and e2 = y, the planar arm's circle
    ref_normal: tuple = _vec((0.0, 0.0, 1.0), lambda v: len(v) == 3 and _finite_all(v) and sum(x * x for x in v) > 0,
                             "a non-zero [x, y, z] vector")
    ref_joint_amplitude_rad: float = _num(0.3, _nonneg, "a finite number >= 0 rad")
    ref_radius_m: float = _num(0.4, _positive, "a finite number > 0 m")
    ref_period_s: float = _num(10.0, _positive, "a finite number > 0 s")
    ref_phase_rad: float = _num(3.39, lambda v: math.isfinite(v), "a finite angle in rad")
    elbow: str = _str("down", ("up", "down"))
    A_init: float = _num(0.85, _unit_closed, "a number in [0, 1]")
    T_init: float = _num(0.8, _unit_closed, "a number in [0, 1]")
    # human torque: a sum of sinusoids per joint, scaled so max ||tau_h|| = tau_h_max
    tau_h_harmonics: float = _num(6.0, lambda v: v >= 1 and v == int(v), "an integer >= 1")
    tau_h_max_freq_hz: float = _num(1.0, _positive, "a finite number > 0 Hz")
    # the other human families of cogsym.sim.humans (all ASSUMPTIONS, the paper has only
    # "bounded randomness"): bang-bang switching times (exponential, this mean), the noise's
    # cut-off, and impulses of this length at exponential gaps of this mean
    human_switch_mean_s: float = _num(0.5, _positive, "a finite number > 0 s")
    human_noise_cutoff_hz: float = _num(2.0, _positive, "a finite number > 0 Hz")
    human_pulse_s: float = _num(0.1, _positive, "a finite number > 0 s")
    human_pulse_gap_mean_s: float = _num(2.0, _positive, "a finite number > 0 s")


# ASSUMPTION: the paper states the MPC's problem (15) but none of its values: every value of [mpc]
# (horizon, weights, solver, tolerances) is cogsym's choice
@dataclass(frozen=True, kw_only=True)
class MpcParams(Section):
    """The receding-horizon MPC of problem (15) (cogsym.control.mpc); every value is an ASSUMPTION."""

    _section = "mpc"
    horizon: float = _num(20.0, lambda v: 1 <= v <= 500 and v == int(v), "an integer in [1, 500]")
    # stage length; equal to the paper's sim.dt_s, so that its warm start shifts by exactly one stage
    dt_s: float = _num(0.01, lambda v: 0 < v <= 1.0, "a number in (0, 1] s")
    # weights of (15): ||q - q_d||^2, ||qd - qd_d||^2, ||tau_r||^2, u_A^2, (A - A_d)^2
    w_q: float = _num(100.0, _nonneg, "a finite number >= 0")
    w_qd: float = _num(1.0, _nonneg, "a finite number >= 0")
    # 1e-5: (15) penalises the whole torque, gravity compensation included; at 1e-3 the
    # MPC tracked with J_e = 0.0625 rad even without obstacle or disturbance
    # (examples/configs/mpc_tracking_wtau1e-3.toml), at 1e-5 with 7.2e-5 rad
    w_tau: float = _num(1e-5, _nonneg, "a finite number >= 0")
    w_uA: float = _num(1.0, _nonneg, "a finite number >= 0")
    w_A: float = _num(1.0, _nonneg, "a finite number >= 0")
    safety_form: str = _str("dcbf", ("dcbf", "state"))
    gamma: float = _num(0.2, lambda v: 0 < v <= 1, "a number in (0, 1]")
    # torque limit of the MPC when control.tau_r_max_Nm is inf (an NLP needs bounds)
    tau_max_Nm: float = _num(300.0, _positive, "a finite number > 0 N m")
    # the obstacle radius is tightened by 1/2 a_d T^2, the worst-case end-effector
    # deviation after T seconds of unmodelled human torque (see cogsym.control.mpc.tightening)
    tightening_time_s: float = _num(0.05, _nonneg, "a finite number >= 0 s")
    # fatrop (bundled with CasADi) by default, at tol = 1e-6 (mpc.tol): at fatrop's own 1e-8 it
    # stops without success on solves near the obstacle (examples/configs/mpc_fatrop_tol1e-8.toml;
    # docs/guides/mpc.md)
    solver: str = _str("fatrop", ("fatrop", "ipopt"))
    # the Hessian of the compiled oracle: "exact" (of the Lagrangian, through RK4 of the dynamics),
    # or "gauss-newton" (the costs' own, which are sums of squares: the dynamics' and the safety
    # rows' curvature left out), whose oracle builds in a fraction of the time for a 6- or 7-DOF arm
    # (docs/guides/mpc.md); the interpreted reference (compiled = False) stays exact
    hessian: str = _str("exact", ("exact", "gauss-newton"))
    max_iter: float = _num(100.0, lambda v: v >= 0 and v == int(v), "an integer >= 0")
    # NLP tolerance and initial barrier parameter of warm-started solves of both solvers
    # (they start close to the solution, so a small mu_init saves iterations)
    tol: float = _num(1e-6, lambda v: 0 < v < 1, "a number in (0, 1)")
    mu_init: float = _num(1e-4, lambda v: 0 < v < 1e3, "a number > 0")
    # initial barrier parameter of cold starts (the first solve, and the retry after a
    # failed warm start): the solvers' own default
    mu_init_cold: float = _num(0.1, lambda v: 0 < v < 1e3, "a number > 0")
    # a start (warm or cold) whose constraint violation max(lbg - g, g - ubg) exceeds this
    # is not handed to the solver: fatrop can stall inside its first iteration, never
    # returning, from starts that violate the dynamics by many orders of magnitude, while a
    # closed-loop start violates them by well under 1e3 (docs/guides/mpc.md)
    max_start_violation: float = _num(1e6, _positive, "a finite number > 0")
    # a solve slower than this falls back to the CBF-QP for that step
    time_budget_s: float = _num(0.1, _positive, "a finite number > 0 s")
    # the QP solver of the real-time iteration (method "mpc-rti", cogsym.control.mpc.rti): cogsym's
    # stage-wise interior point ("riccati") or a CasADi conic plugin, chosen by timing each (python
    # examples/bench_scaling.py --rti-qp-solvers ...)
    rti_qp_solver: str = _str("riccati", ("riccati", "qrqp", "daqp", "osqp", "piqp"))
    # which MPC's input passes through the CBF-QP's hard rows with their margins before it is applied
    # (a safety filter: the input nearest the MPC's that meets them): the real-time iteration's ("rti"),
    # both ("all") or neither ("none"); the converged MPC is (15) as the paper states it unless "all"
    safety_filter: str = _str("rti", ("rti", "all", "none"))


@dataclass(frozen=True, kw_only=True)
class EnvelopeParams(Section):
    """How hard ``cogsym envelope`` (cogsym.certify.envelope) searches the operating set: ``samples``
    states, ``refine_rounds`` rounds of a local search around the ``refine_states`` worst, and the hold
    certificate at ``hold_states`` states, from ``seed``."""

    _section = "envelope"
    samples: float = _num(50_000.0, lambda v: 100 <= v <= 1e8 and v == int(v), "an integer in [100, 1e8]")
    refine_states: float = _num(200.0, lambda v: 0 <= v <= 1e6 and v == int(v), "an integer in [0, 1e6]")
    refine_rounds: float = _num(40.0, lambda v: 0 <= v <= 100 and v == int(v), "an integer in [0, 100]")
    hold_states: float = _num(300.0, lambda v: 0 <= v <= 1e6 and v == int(v), "an integer in [0, 1e6]")
    seed: float = _num(0.0, lambda v: 0 <= v < 2**63 and v == int(v), "an integer >= 0")


#: sections (None: the whole section) and fields that are read at run time; everything
#: else is compiled into a model, so a model must be built from the same values
RUNTIME_ONLY: dict[str, tuple[str, ...] | None] = {"sim": None, "scenario": None, "mpc": None, "envelope": None,
                                                   "safety": ("tau_h_max_Nm", "tau_h_max_rule")}

#: the human-torque bound's fields of the safety section, a run's choice (:data:`RUNTIME_ONLY`)
BOUND_FIELDS = RUNTIME_ONLY["safety"]
#: the sections read at run time whole: the sections of :class:`Settings`
SETTINGS_SECTIONS = tuple(sec for sec, fields in RUNTIME_ONLY.items() if fields is None)


@dataclass(frozen=True, kw_only=True)
class Settings:
    """What a run chooses and no build compiles (:data:`RUNTIME_ONLY`): the loop (``sim``), the
    scenario, the MPC, the envelope search, and the human-torque bound of a run that gives none
    (``tau_h_max_Nm``, ``tau_h_max_rule``, the fields of ``[safety]`` of the same names). One TOML
    file holds both halves; :attr:`Params.settings` is a parameter set's own, and
    ``LoadedModel.with_settings`` runs a built model with others."""

    sim: SimParams = field(default_factory=SimParams)
    scenario: ScenarioParams = field(default_factory=ScenarioParams)
    mpc: MpcParams = field(default_factory=MpcParams)
    envelope: EnvelopeParams = field(default_factory=EnvelopeParams)
    tau_h_max_Nm: float = 1.0
    tau_h_max_rule: str = "given"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in SETTINGS_SECTIONS and not isinstance(getattr(self, f.name), cls := f.default_factory):
                raise ParameterError(f"Settings.{f.name}: expected a {cls.__name__}, got {type(getattr(self, f.name)).__name__}")
        if (why := check_tau_h_max(self.tau_h_max_Nm)) is not None:
            raise ParameterError(f"safety.tau_h_max_Nm = {self.tau_h_max_Nm!r}: {why}")
        object.__setattr__(self, "tau_h_max_Nm", float(self.tau_h_max_Nm))
        if self.tau_h_max_rule not in ("given", "envelope"):
            raise ParameterError(f"safety.tau_h_max_rule = {self.tau_h_max_rule!r}: expected \"given\" or \"envelope\"")

    def bound(self, tau_h_max: float | None = None) -> float:
        """The human-torque bound of a run: ``tau_h_max`` where one is given, else ``tau_h_max_Nm``."""
        return self.tau_h_max_Nm if tau_h_max is None else float(tau_h_max)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The settings as parameter sections (what ``Params.from_dict`` reads)."""
        return ({sec: getattr(self, sec).to_dict() for sec in SETTINGS_SECTIONS}
                | {"safety": {k: getattr(self, k) for k in BOUND_FIELDS}})


_SECTIONS: dict[str, type] = {
    "arm": ArmParams,
    "safety": SafetyParams,
    "uncertainty": UncertaintyParams,
    "cognitive": CognitiveParams,
    "authority": AuthorityParams,
    "regulator": RegulatorParams,
    "control": ControlParams,
    "sim": SimParams,
    "scenario": ScenarioParams,
    "mpc": MpcParams,
    "envelope": EnvelopeParams,
}


@dataclass(frozen=True, kw_only=True)
class Params:
    """All parameters of a study; defaults are Table 1 plus the documented assumptions."""

    arm: ArmParams = field(default_factory=ArmParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    uncertainty: UncertaintyParams = field(default_factory=UncertaintyParams)
    cognitive: CognitiveParams = field(default_factory=CognitiveParams)
    authority: AuthorityParams = field(default_factory=AuthorityParams)
    regulator: RegulatorParams = field(default_factory=RegulatorParams)
    control: ControlParams = field(default_factory=ControlParams)
    sim: SimParams = field(default_factory=SimParams)
    scenario: ScenarioParams = field(default_factory=ScenarioParams)
    mpc: MpcParams = field(default_factory=MpcParams)
    envelope: EnvelopeParams = field(default_factory=EnvelopeParams)

    def __post_init__(self) -> None:
        c, dt = self.control, self.sim.dt_s
        radius = sampled_loop_radius(c.Kp, c.Kd, dt)
        if not radius < 1.0:
            raise ParameterError(
                f"control.Kp = {c.Kp:g}, control.Kd = {c.Kd:g} with sim.dt_s = {dt:g} s: the sampled computed-torque "
                f"loop is unstable (error dynamics e'' = -Kp e - Kd e' under a zero-order hold of dt: spectral "
                f"radius {radius:.3g} >= 1); use sim.dt_s < {largest_stable_dt(c.Kp, c.Kd):.3g} s or lower gains"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: "Params | None" = None) -> "Params":
        """Override ``base`` (default: Table 1) with a nested mapping ``{section: {key: value}}``."""
        base = base or cls()
        if not isinstance(data, Mapping):
            raise ParameterError(f"parameters must be a table of sections, got {type(data).__name__}")
        updates = {}
        for sec, values in data.items():
            if sec not in _SECTIONS:
                raise ParameterError(f"unknown parameter section [{sec}]: valid sections are {', '.join(_SECTIONS)}")
            updates[sec] = _SECTIONS[sec].from_table(values, getattr(base, sec))
        return dataclasses.replace(base, **updates)

    @classmethod
    def from_toml(cls, path: str | Path, base: "Params | None" = None) -> "Params":
        """Load overrides from a TOML file (see module docstring)."""
        return cls.from_dict(read_toml(path), base)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (JSON-serialisable except ``inf``, which json writes as Infinity)."""
        return {sec: getattr(self, sec).to_dict() for sec in _SECTIONS}

    def compiled_part(self) -> dict[str, dict[str, Any]]:
        """:meth:`to_dict` without what is read at run time (:data:`RUNTIME_ONLY`)."""
        out = {}
        for sec, fields in self.to_dict().items():
            skip = RUNTIME_ONLY.get(sec, ())
            if skip is None:
                continue
            out[sec] = {k: v for k, v in fields.items() if k not in skip}
        return out

    @property
    def settings(self) -> Settings:
        """This parameter set's run-time half (:class:`Settings`)."""
        return Settings(**{sec: getattr(self, sec) for sec in SETTINGS_SECTIONS},
                        **{k: getattr(self.safety, k) for k in BOUND_FIELDS})

    def with_settings(self, settings: Settings) -> "Params":
        """These parameters with their run-time half replaced by ``settings`` (validated again: the
        sample time meets the gains)."""
        bound = {k: getattr(settings, k) for k in BOUND_FIELDS}
        return dataclasses.replace(self, **{sec: getattr(settings, sec) for sec in SETTINGS_SECTIONS},
                                   safety=dataclasses.replace(self.safety, **bound))

    def override(self, **sections: Mapping[str, Any]) -> "Params":
        """``params.override(arm={"masses_kg": (1.2, 0.5)})``: a validated copy."""
        return Params.from_dict(sections, base=self)

    def to_toml(self, comments: bool = True) -> str:
        """Every parameter as TOML that :meth:`from_toml` reads back to these values; with
        ``comments``, each section's docstring and each key's comment, unit and rule above it."""
        lines: list[str] = []
        for sec, cls in _SECTIONS.items():
            section = getattr(self, sec)
            notes = _field_comments(cls) if comments else {}
            if lines:
                lines.append("")
            if comments:
                lines += [f"# {ln}".rstrip() for ln in (cls.__doc__ or "").strip().splitlines()]
            lines.append(f"[{sec}]")
            for f in dataclasses.fields(section):
                if comments:
                    lines += [f"# {ln}".rstrip() for ln in notes.get(f.name, [])]
                    unit = _unit(f.name)
                    lines.append(f"# allowed: {f.metadata['allowed']}" + (f" [{unit}]" if unit else ""))
                lines.append(f"{f.name} = {_toml_value(getattr(section, f.name))}")
        return "\n".join(lines) + "\n"


#: unit of a parameter, from the suffix of its name
_UNITS = (("_kg_m2", "kg m^2"), ("_m_s2", "m/s^2"), ("_rad_s", "rad/s"), ("_Nm", "N m"), ("_kg", "kg"),
          ("_rad", "rad"), ("_m", "m"), ("_s", "s"), ("_Hz", "Hz"))


def _unit(name: str) -> str:
    return next((u for suffix, u in _UNITS if name.endswith(suffix)), "")


def _field_comments(cls: type) -> dict[str, list[str]]:
    """The comment lines directly above each field of a section's class body."""
    import inspect
    import re

    out, block = {}, []
    for line in inspect.getsource(cls).splitlines()[1:]:
        text = line.strip()
        if text.startswith("#"):
            block.append(text.lstrip("#").strip())
            continue
        m = re.match(r"([A-Za-z_]\w*)\s*:", text)
        if m and block:
            out[m.group(1)] = block
        block = []
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)
