"""The envelope: the largest human-torque bound at which every step is feasible, and why.

The guarantee cogsym states for a compiled model (its barriers, class-K gains, margins, torque
limits), its sample time dt and its declared model-error box, at a human-torque bound tau:

    Inside the envelope (tau <= tau_h_max_guaranteed), from every state of the operating set
    C = {x : psi_ij(x) >= 0 for every hard barrier i and chain element j < r_i, A, T in [0, 1]}
    with alpha in [eps, 1 - eps], for every human torque with ||tau_h(t)|| <= tau, every arm in
    the box and the input held over dt, every step meets every hard row with its margins (no
    relaxation, no fallback, no MARGIN_UNMET), and every hard barrier h_i stays >= 0 at every
    instant.

The argument (docs/theory/safety.md):

1. A step's input meets each hard row with its margins (cogsym.symbolic.margins): then every
   chain element stays >= 0 over the hold, for every arm in the box and every human torque, so
   the next sample starts in C (the margins' argument; the sampled-data margin's remainder is
   checked by :func:`hold_certificate`, not proved).
2. At every state of C the step finds such an input (feasibility): checked by this module's
   search over C, not proved.
3. By induction over the samples, every step of every run that starts in C is feasible and
   every hard barrier holds.

:func:`compute_envelope` checks 2 numerically: it samples C (uniformly, and on its boundary where
rows bind: the speed bound, psi_1 = 0 of every position barrier, alpha at eps and 1 - eps, with
random references so that the nominal input varies), finds each state's largest bound at which
the compiled step succeeds (:func:`_least_bounds`: exactly where it may be among the least), then
refines the worst states by a local search that stays in C and polishes each valley of the bound it
found to its bottom (:func:`_polish`), unless a state already fails at 0 N m (more states cannot
lower a least bound of 0). The envelope is the least of those bounds; the worst state (the witness) is kept, with
the hard rows that conflict there and whether the torque limit binds
(:func:`cogsym.certify.feasibility.robust_feasibility`). It then runs :func:`hold_certificate` at
the envelope over the witness, the worst states and random ones, which checks 1 for the sampled-data
margin. Both checks are a finite search, stated as such: an envelope is evidence, not a proof.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import casadi as cs
import numpy as np

from cogsym.compile.runtime import MAP_THREADS, Batched, LoadedModel
from cogsym.control.fast import FastStep
from cogsym.certify.physical import physical_limit, sampled_limit
from cogsym.declare.derive import two_digits_down
from cogsym.declare.params import Params, Settings, mass_corners
from cogsym.errors import ControlError, ModelError
from cogsym.files import locked, write_text
from cogsym.integrate import hold_path
from cogsym.status import Status

#: the search's cap (N m): a bound above it is reported as "at least" the cap
TAU_CAP = 20.0
#: the search's resolution (N m): RESOLUTION, or RESOLUTION_REL of the bound where that is finer, but not
#: below RESOLUTION_FLOOR (:func:`resolution`): an arm whose bound is a few mN m gets one, not 0
RESOLUTION = 0.01
RESOLUTION_REL = 0.1
RESOLUTION_FLOOR = 1e-4
#: the first bound a state's search tries above 0 (N m)
GALLOP_START = 0.04
#: sub-steps of a hold in the hold certificate (RK4): its integration error is below 1e-9 of a
#: row's scale at the models' rates, far below the margins it checks
CERT_SUBSTEPS = 40
#: a hold uses its margin when its loss exceeds this tolerance (relative to 1 + |psi_k|): the
#: certificate's own RK4 error
CERT_TOL = 1e-9
#: the local search's step, relative to the joints' ranges and the speed bound, and its decay per round
REFINE_SIGMA, REFINE_DECAY = 0.05, 0.8
#: the local search refines the worst states of three strata of alpha: within this of eps, of 1 - eps, between
ALPHA_STRATUM = 0.05
#: the hold certificate checks the holds of this many worst states (and ``envelope.hold_states`` random ones)
HOLD_WORST = 50
#: a position row is one the state lies on when |psi_1| is below this (relative to 1 + the largest |psi_1|)
ACTIVE_TOL = 1e-6
#: the polish (:func:`_polish`): the valleys it searches per stratum of alpha (among the POLISH_SCAN least
#: bounds, farther apart than POLISH_DISTINCT), the nearby states per move and round, the rounds, and each
#: move's step (relative, as REFINE_SIGMA): its growth on a success, its shrinking otherwise, its least and
#: its largest
POLISH_STATES, POLISH_SCAN, POLISH_DISTINCT = 4, 2000, 0.1
POLISH_CHILDREN, POLISH_ROUNDS = 4, 30
POLISH_GROW, POLISH_SHRINK, POLISH_MIN, POLISH_MAX = 1.5, 0.5, 1e-4, 0.2
#: the polish's moves: the joint angles alone, the joint speeds alone, alpha alone
MOVES = ("q", "qd", "alpha")
#: the version of the search: a cached envelope from another version is computed again
SEARCH_VERSION = 14


def resolution(tau):
    """The search's resolution at a bound near ``tau`` (N m; an array or a number):
    min(RESOLUTION, max(RESOLUTION_REL tau, RESOLUTION_FLOOR))."""
    return np.minimum(RESOLUTION, np.maximum(RESOLUTION_REL * np.asarray(tau, float), RESOLUTION_FLOOR))


@dataclass(frozen=True)
class Envelope:
    """What :func:`compute_envelope` found (module docstring). ``hold_ratio``: the largest share of
    its position rows' second-order hold claim that a checked hold used (<= 1: the claim covered every
    checked hold; above, the third-order rest showed, though psi may still have stayed >= 0)."""

    model: str
    build: str
    tau_h_max_guaranteed: float
    masses_rel: float
    dt: float
    limited_by: list[str]
    witness: dict
    states: int
    hold_psi_min: float
    hold_ratio: float
    hold_checks: int
    settings: dict = field(default_factory=dict)
    #: the physical limit (:mod:`cogsym.certify.physical`): no controller guarantees a bound above it
    #: (None: no torque is limited), and where it is set
    tau_h_max_physical: float | None = None
    physical: dict = field(default_factory=dict)
    #: the sampled-data limit (:func:`cogsym.certify.physical.sampled_limit`): no controller sampled at dt
    #: guarantees a bound above it (None: no speed barrier), and where it is set
    tau_h_max_sampled: float | None = None
    sampled: dict = field(default_factory=dict)

    @property
    def valid(self) -> bool:
        """The hold certificate checked some holds and found every one keeping its rows' last chain
        element >= 0."""
        return self.hold_checks > 0 and self.hold_psi_min >= -CERT_TOL

    def summary(self) -> dict:
        """The JSON line ``cogsym envelope`` ends with."""
        return {"model": self.model, "tau_h_max_guaranteed": self.tau_h_max_guaranteed, "masses_rel": self.masses_rel,
                "dt": self.dt, "limited_by": self.limited_by, "states": self.states,
                "hold_psi_min": self.hold_psi_min, "hold_ratio": self.hold_ratio, "valid": self.valid,
                "tau_h_max_physical": self.tau_h_max_physical, "tau_h_max_sampled": self.tau_h_max_sampled,
                "build": self.build}

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------------
# the operating set and the model's pieces the search needs


@dataclass(frozen=True)
class _Pieces:
    """Casadi Functions of the model that the search evaluates on many states at once."""

    chain: cs.Function  # x, alpha -> every hard row's chain elements (>= 0 in C), stacked
    last: cs.Function  # x, alpha -> psi_last (mh), Ld (mh, n), class_k(psi_last) (mh)
    speed: cs.Function | None  # qd -> h of the speed barrier (to find the speed bound along a direction)
    position: tuple  # the indices among the hard rows of the relative-degree-2 rows
    psi1: cs.Function | None  # x, alpha -> their psi_1's gradients in qd (rows, n) and values (rows), stacked
    hard: np.ndarray  # indices of the hard rows among all rows


def why_no_envelope(loaded: LoadedModel) -> str | None:
    """Why no envelope can be searched for ``loaded`` (None when one can): a model loaded with the
    CasADi backend, or one with no hard barrier or no hard speed barrier (the search raises
    ModelError with this reason)."""
    model = loaded.model
    if loaded.backend != "c" or loaded.build is None:
        return "the envelope is searched with the compiled step: load the model with backend='c'"
    hard = [d.barrier for d in model.derived if d.barrier.hard]
    if not hard:
        return f"model {model.name!r} has no hard barrier: there is no guarantee to state, so no envelope"
    if not any(b.kind == "velocity" for b in hard):
        return (f"model {model.name!r} has no hard speed barrier (kind 'velocity'): its operating set is unbounded "
                "in the joint speeds, so no envelope can be searched; declare a speed bound")
    return None


def _pieces(loaded: LoadedModel) -> _Pieces:
    model = loaded.model
    system = model.system
    x, alpha = system.x, system.alpha
    if (reason := why_no_envelope(loaded)) is not None:
        raise ModelError(reason)
    hard = [i for i, d in enumerate(model.derived) if d.barrier.hard]
    derived = [model.derived[i] for i in hard]
    chain = cs.vertcat(*[p for d in derived for p in d.psi])
    s = cs.SX.sym("s")
    class_k = cs.vertcat(*[cs.substitute(d.barrier.class_k_at(d.relative_degree - 1)(s), s, d.psi[-1])
                           for d in derived])
    last = cs.Function("last", [x, alpha], [cs.vertcat(*[d.psi[-1] for d in derived]),
                                            cs.vertcat(*[d.Ld_psi for d in derived]), class_k])
    speeds = [d for d in derived if d.barrier.kind == "velocity"]
    qd = system.qd
    speed = cs.Function("speed", [qd], [cs.substitute(speeds[0].h, x[: system.n], cs.DM.zeros(system.n))])
    position = tuple(k for k, d in enumerate(derived) if d.relative_degree == 2)
    psi1 = cs.vertcat(*[derived[k].psi[1] for k in position])
    psi1_fn = cs.Function("psi1", [x, alpha], [cs.jacobian(psi1, qd), psi1]) if position else None
    return _Pieces(cs.Function("chain", [x, alpha], [chain]), last, speed, position, psi1_fn, np.array(hard))


def _speed_bound(pieces: _Pieces, directions: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """For unit directions d (count, n) from speeds ``base`` (count, n, inside the speed bound; zero
    by default), the step s >= 0 with h_v(base + s d) = 0 (the bound's set is convex, so each ray
    leaves it once)."""
    count = len(directions)
    base = np.zeros_like(directions) if base is None else base
    f = Batched(pieces.speed, count)

    def h(s):
        return np.asarray(f((base + s[:, None] * directions).T)).ravel()

    lo, hi = np.zeros(count), np.ones(count)
    for _ in range(60):  # grow until outside
        out = h(hi)
        if np.all(out < 0):
            break
        hi = np.where(out >= 0, hi * 2.0, hi)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        inside = h(mid) >= 0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    return lo


def _psi1(pieces: _Pieces, x: np.ndarray, alpha: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per position row, psi_1's gradient in qd (rows, count, n) and value (rows, count) at the states."""
    m, k = len(alpha), len(pieces.position)
    g, v = Batched(pieces.psi1, m)(x.T, alpha[None, :])
    return g.reshape(k, m, n), v.reshape(k, m)


def _onto(pieces: _Pieces, x: np.ndarray, alpha: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """x with each state's speeds moved, by the least change, onto psi_1 = 0 of the position rows
    ``rows[:, k]`` says (psi_1 is affine in qd, so one least-squares step lands on every one at once)."""
    if not pieces.position or not rows.any():
        return x
    moved = np.flatnonzero(rows.any(axis=0))
    g, v = _psi1(pieces, x[moved], alpha[moved], n)
    x = x.copy()
    for j, i in enumerate(moved):
        on = np.flatnonzero(rows[:, i])
        x[i, n : 2 * n] -= np.linalg.lstsq(g[on, j], v[on, j], rcond=None)[0]
    return x


def _onto_bound(pieces: _Pieces, x: np.ndarray, alpha: np.ndarray, rows: np.ndarray, at_bound: np.ndarray, n: int,
                rng) -> np.ndarray:
    """x (its speeds on psi_1 = 0 of ``rows``, by :func:`_onto`) with the speeds of the states ``at_bound``
    moved along a random direction that keeps those psi_1 (their gradients' null space) onto the speed
    bound: the corners of C where position rows meet the speed bound. A state whose rows leave no such
    direction, or whose speeds are already past the bound, is left as it is."""
    idx, dirs = [], []
    corners = np.flatnonzero(at_bound & rows.any(axis=0)) if pieces.position else np.zeros(0, int)
    g = _psi1(pieces, x[corners], alpha[corners], n)[0] if len(corners) else None
    for j, i in enumerate(corners):
        on = np.flatnonzero(rows[:, i])
        _, sv, vt = np.linalg.svd(g[on, j])
        null = vt[int(np.sum(sv > 1e-12 * max(sv.max(), 1.0))):]
        if len(null):
            d = rng.normal(size=len(null)) @ null
            idx.append(i)
            dirs.append(d / np.linalg.norm(d))
    if not idx:
        return x
    idx = np.array(idx)
    qd = x[idx, n : 2 * n]
    inside = np.asarray(Batched(pieces.speed, len(idx))(qd.T)).ravel() >= 0
    idx, qd, dirs = idx[inside], qd[inside], np.array(dirs)[inside]
    if len(idx):
        x = x.copy()
        x[idx, n : 2 * n] = qd + _speed_bound(pieces, dirs, qd)[:, None] * dirs
    return x


def _joint_box(loaded: LoadedModel) -> tuple[np.ndarray, np.ndarray]:
    n = loaded.model.system.n
    limits = loaded.model.spec.robot.joint_limits()
    lo, hi = np.full(n, -np.pi), np.full(n, np.pi)
    if limits is not None:
        lower, upper = np.array(limits.lower, float), np.array(limits.upper, float)
        lo, hi = np.where(np.isfinite(lower), lower, lo), np.where(np.isfinite(upper), upper, hi)
    return lo, hi


@dataclass
class _States:
    """A batch of step inputs: x (count, nx), alpha (count,), the references and the other inputs."""

    x: np.ndarray
    alpha: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    c_task: np.ndarray
    disturbed: np.ndarray

    def __len__(self) -> int:
        return len(self.alpha)

    def take(self, idx) -> "_States":
        return _States(*(getattr(self, f)[idx] for f in ("x", "alpha", "q_d", "qd_d", "qdd_d", "c_task", "disturbed")))

    @staticmethod
    def concat(parts: list["_States"]) -> "_States":
        return _States(*(np.concatenate([getattr(p, f) for p in parts])
                         for f in ("x", "alpha", "q_d", "qd_d", "qdd_d", "c_task", "disturbed")))


def _in_operating_set(pieces: _Pieces, x: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    out = np.asarray(Batched(pieces.chain, len(alpha))(x.T, alpha[None, :]))
    return np.all(out >= 0, axis=0)


def _with_references(rng, x: np.ndarray, alpha: np.ndarray, n: int) -> _States:
    count = len(alpha)
    q, qd = x[:, :n], x[:, n : 2 * n]
    return _States(x, alpha, q + rng.normal(0.0, 0.3, (count, n)), qd + rng.normal(0.0, 1.0, (count, n)),
                   rng.normal(0.0, 3.0, (count, n)), rng.uniform(0.0, 1.0, count), rng.integers(0, 2, count) > 0)


def sample_operating_set(loaded: LoadedModel, count: int, rng) -> _States:
    """About ``count`` states of the operating set C with step inputs (module docstring): joint
    angles uniform in the joints' ranges (+-pi where a joint has none), speed directions uniform on
    the sphere at the speed bound (half of them) or inside it, a third of them moved onto psi_1 = 0 of
    a random position barrier (a third of those onto two), those at the speed bound kept on it where
    the rows leave a direction to (:func:`_onto_bound`); alpha at eps, at 1 - eps or uniform between;
    only states of C kept."""
    pieces = _pieces(loaded)
    params = loaded.params
    n = loaded.model.system.n
    eps = params.authority.eps
    lo, hi = _joint_box(loaded)
    parts, total, tries = [], 0, 0
    while total < count and tries < 50:
        tries += 1
        m = max(2 * (count - total), 1000)
        q = rng.uniform(lo, hi, (m, n))
        d = rng.normal(size=(m, n))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        vmax = _speed_bound(pieces, d)
        scale = np.where(rng.uniform(size=m) < 0.5, 1.0, rng.uniform(size=m) ** (1.0 / n))
        qd = d * (vmax * scale)[:, None]
        A = rng.uniform(params.safety.A_min, 1.0, m)
        T = rng.uniform(0.0, 1.0, m)
        x = np.concatenate([q, qd, A[:, None], T[:, None]], axis=1)
        alpha = np.select([rng.uniform(size=m) < 1 / 3, rng.uniform(size=m) < 0.5], [1.0 - eps, eps],
                          rng.uniform(eps, 1.0 - eps, m))
        if pieces.position:
            k = len(pieces.position)
            rows = np.zeros((k, m), bool)
            onto = np.flatnonzero(rng.uniform(size=m) < 1 / 3)
            rows[rng.integers(0, k, onto.size), onto] = True
            if k > 1:  # a third of those onto two rows at once, the corners of C where rows meet
                pair = onto[rng.uniform(size=onto.size) < 1 / 3]
                rows[rng.integers(0, k, pair.size), pair] = True
            x = _onto_bound(pieces, _onto(pieces, x, alpha, rows, n), alpha, rows, scale == 1.0, n, rng)
        keep = _in_operating_set(pieces, x, alpha)
        parts.append(_with_references(rng, x[keep], alpha[keep], n))
        total += int(keep.sum())
    states = _States.concat(parts)
    return states.take(np.arange(min(count, len(states))))


# ----------------------------------------------------------------------------------------------
# the compiled step on many states at once


class _Stepper:
    """The compiled step (proposed method) at many states, with a bound per state."""

    def __init__(self, loaded: LoadedModel):
        self.fast = FastStep(loaded, tau_h_max=0.0)  # at loaded's sample time
        self.layout = self.fast.layout

    def outputs(self, states: _States, tau: np.ndarray, check_only: bool = False) -> np.ndarray:
        """The step's outputs (count, n_out) at the states, each at its own bound ``tau`` (count,)."""
        return self.fast.batch(states.x, states.alpha, states.c_task, 0.0, states.disturbed, states.q_d,
                               states.qd_d, states.qdd_d, tau_h_max=tau, check_only=check_only,
                               threads=MAP_THREADS).out

    def feasible(self, states: _States, tau: np.ndarray) -> np.ndarray:
        """Per state: the step met every hard row with its margins (its status is OK, or MARGIN_BLENDED),
        by the C step's check (``check_only``): a step proved unable to stops early, and the rare step
        that met them only within its margins' tolerance after such a proof counts as not met."""
        off, _ = self.layout.outputs["status"]
        return _succeeded(self.outputs(states, tau, check_only=True)[:, off])


def _succeeded(status: np.ndarray) -> np.ndarray:
    return (np.asarray(status).astype(np.int64) & ~int(Status.MARGIN_BLENDED)) == 0


def _strata(alpha: np.ndarray, eps: float) -> np.ndarray:
    """Each state's stratum of alpha: 0 within ALPHA_STRATUM of eps, 2 within it of 1 - eps, 1 between."""
    return np.digitize(alpha, [eps + ALPHA_STRATUM, 1.0 - eps - ALPHA_STRATUM])


def _least_bounds(stepper: _Stepper, states: _States, strata: np.ndarray, keep: int,
                  ceiling: np.ndarray | None = None) -> np.ndarray:
    """Per state, the largest bound (to :func:`resolution`, at most TAU_CAP) at which the step succeeds, 0
    where it fails at 0: exact for the ``keep`` least of each stratum, and so for the least of all.

    Each state keeps an interval [lo, hi): the step succeeds at lo and fails at hi. The first
    probe above lo is GALLOP_START, then 4 lo (a failing step costs a hundred succeeding ones, and
    bounds are mostly far below TAU_CAP); once a state has failed, its interval is halved. A state
    stops when its interval is resolution(hi) wide, or when lo reaches its stratum's threshold: the
    ``keep``-th least hi in the stratum (or ``ceiling[stratum]``, when smaller: the least bounds
    already known). Such a state's bound is at least every bound that the ``keep`` least have;
    it is reported as lo, a lower bound of its own."""
    count = len(states)
    lo = np.zeros(count)
    hi = np.full(count, np.inf)
    ceiling = np.full(3, TAU_CAP) if ceiling is None else np.minimum(np.asarray(ceiling, float), TAU_CAP)
    hi[~stepper.feasible(states, np.zeros(count))] = 0.0
    while True:
        threshold = ceiling.copy()
        for k in range(3):
            his = np.sort(hi[strata == k])
            if len(his) >= keep:
                threshold[k] = min(threshold[k], his[keep - 1])
        cap = threshold[strata]
        active = (hi - lo > resolution(hi)) & (lo < cap)
        if not active.any():
            break
        idx = np.flatnonzero(active)
        probe = np.where(np.isfinite(hi[idx]), 0.5 * (lo[idx] + hi[idx]),
                         np.minimum(np.maximum(GALLOP_START, 4.0 * lo[idx]), cap[idx]))
        ok = stepper.feasible(states.take(idx), probe)
        lo[idx[ok]], hi[idx[~ok]] = probe[ok], probe[~ok]
    return np.where(hi > 0.0, lo, 0.0)


def _perturb(loaded: LoadedModel, pieces: _Pieces, base: _States, sigma, rng, move: str = "all",
             speed_scale: float | None = None) -> tuple[_States, np.ndarray]:
    """Nearby states of C and the index of each one's base state: angles and speeds moved by ``sigma``
    (relative to the joints' ranges and to ``speed_scale``, by default the largest speed of ``base``; a
    number or one per state), alpha moved by sigma / 2 within [eps, 1 - eps]; ``move`` "all", or one of
    MOVES alone. A state's speeds are put back onto the boundaries of C its base state lies on (the speed
    bound, psi_1 = 0 of a position row), where bounds are least at such states; a state that then lies
    outside C is dropped. Each state gets references of its own (:func:`_with_references`)."""
    n = loaded.model.system.n
    eps = loaded.params.authority.eps
    lo, hi = _joint_box(loaded)
    x = base.x.copy()
    m = len(base)
    sigma = np.broadcast_to(np.asarray(sigma, float), (m,))[:, None]
    x[:, :n] += (move in ("all", "q")) * rng.normal(0.0, 1.0, (m, n)) * sigma * (hi - lo) / 2
    vmax = np.max(np.linalg.norm(base.x[:, n : 2 * n], axis=1)) + 1e-9 if speed_scale is None else speed_scale
    x[:, n : 2 * n] += (move in ("all", "qd")) * rng.normal(0.0, 1.0, (m, n)) * sigma * vmax
    d = x[:, n : 2 * n] / np.maximum(np.linalg.norm(x[:, n : 2 * n], axis=1, keepdims=True), 1e-12)
    bound = _speed_bound(pieces, d)
    speed = np.linalg.norm(x[:, n : 2 * n], axis=1)
    base_d = base.x[:, n : 2 * n] / np.maximum(np.linalg.norm(base.x[:, n : 2 * n], axis=1, keepdims=True), 1e-12)
    on_bound = np.linalg.norm(base.x[:, n : 2 * n], axis=1) >= (1.0 - ACTIVE_TOL) * _speed_bound(pieces, base_d)
    x[:, n : 2 * n] = d * np.where(on_bound, bound, np.minimum(speed, bound))[:, None]
    alpha = np.clip(base.alpha + (move in ("all", "alpha")) * rng.normal(0.0, 1.0, m) * sigma[:, 0] / 2,
                    eps, 1.0 - eps)
    if pieces.position:  # back onto psi_1 = 0 of the rows the base state lies on, and the speed bound
        _, v0 = _psi1(pieces, base.x, base.alpha, n)
        rows = np.abs(v0) <= ACTIVE_TOL * (1.0 + np.abs(v0).max(axis=0))
        x = _onto_bound(pieces, _onto(pieces, x, alpha, rows, n), alpha, rows, on_bound, n, rng)
    keep = _in_operating_set(pieces, x, alpha)
    return _with_references(rng, x[keep], alpha[keep], n), np.flatnonzero(keep)


def _distinct_worst(loaded: LoadedModel, states: _States, best: np.ndarray, strata: np.ndarray) -> np.ndarray:
    """Up to POLISH_STATES states per stratum of alpha, least bound first, each farther than POLISH_DISTINCT
    from those picked before it (the largest difference of angles relative to the joints' ranges, speeds
    relative to the largest speed, alpha relative to its range): the valleys of the bound, not one valley's
    neighbours; among the POLISH_SCAN least of each stratum."""
    n = loaded.model.system.n
    eps = loaded.params.authority.eps
    lo, hi = _joint_box(loaded)
    vmax = np.max(np.linalg.norm(states.x[:, n : 2 * n], axis=1)) + 1e-9
    z = np.concatenate([states.x[:, :n] / (hi - lo), states.x[:, n : 2 * n] / vmax,
                        states.alpha[:, None] / (1.0 - 2.0 * eps)], axis=1)
    picked = []
    for k in range(3):
        mine = []
        for i in np.flatnonzero(strata == k)[np.argsort(best[strata == k])][:POLISH_SCAN]:
            if all(np.max(np.abs(z[i] - z[j])) > POLISH_DISTINCT for j in mine):
                mine.append(i)
            if len(mine) == POLISH_STATES:
                break
        picked += mine
    return np.array(picked, int)


def _polish(loaded: LoadedModel, pieces: _Pieces, stepper: _Stepper, states: _States, best: np.ndarray,
            strata: np.ndarray, rng, say: Callable[..., None],
            rounds: int = POLISH_ROUNDS) -> tuple[_States, np.ndarray, _States, np.ndarray]:
    """A local search to the bottom of each valley of :func:`_distinct_worst`'s states, whose bounds it first
    finds exactly: per state and per move of MOVES (the angles alone, the speeds alone, alpha alone),
    POLISH_CHILDREN nearby states (:func:`_perturb`, with the state's own references, so that a state's bound
    is a function of its x and alpha alone) per round; the least of them replaces the state when its bound is
    lower, and the move's step grows by POLISH_GROW then, shrinks by POLISH_SHRINK otherwise, until every step
    is below POLISH_MIN, a bound reaches 0, or ``rounds`` rounds (POLISH_ROUNDS, or the search's refine_rounds
    where fewer). Returns every state it visited with its bound (exact where it is below the least bounds
    polished, a lower bound of its own elsewhere, as :func:`_least_bounds` says), and the valleys' bottoms
    with theirs."""
    eps = loaded.params.authority.eps
    n = loaded.model.system.n
    idx = _distinct_worst(loaded, states, best, strata)
    cur = states.take(idx)
    cur_best = _least_bounds(stepper, cur, strata[idx], len(idx)) if len(idx) else best[idx]
    visited, bounds = [cur.take(np.arange(len(idx)))], [cur_best.copy()]
    speed_scale = float(np.max(np.linalg.norm(states.x[:, n : 2 * n], axis=1))) + 1e-9
    step = np.full((len(idx), len(MOVES)), REFINE_SIGMA)
    for round_ in range(rounds if len(idx) else 0):
        if not (step >= POLISH_MIN).any() or cur_best.min() <= 0.0:
            break
        for j, move in enumerate(MOVES):
            who = np.flatnonzero(step[:, j] >= POLISH_MIN)
            if not len(who):
                continue
            parents = np.repeat(who, POLISH_CHILDREN)
            moved, kept = _perturb(loaded, pieces, cur.take(parents), step[parents, j], rng, move, speed_scale)
            parents = parents[kept]
            own = cur.take(parents)
            kids = _States(moved.x, moved.alpha, own.q_d, own.qd_d, own.qdd_d, own.c_task, own.disturbed)
            found = (_least_bounds(stepper, kids, _strata(kids.alpha, eps), len(kids), np.full(3, cur_best.max()))
                     if len(kids) else np.zeros(0))
            visited.append(kids)
            bounds.append(found)
            for p in who:
                mine = np.flatnonzero(parents == p)
                if len(mine) and found[mine].min() < cur_best[p]:
                    k = mine[np.argmin(found[mine])]
                    cur.x[p], cur.alpha[p], cur_best[p] = kids.x[k], kids.alpha[k], found[k]
                    step[p, j] = min(POLISH_MAX, step[p, j] * POLISH_GROW)
                else:
                    step[p, j] *= POLISH_SHRINK
        say(f"polishing {len(idx)} valleys: least bound {cur_best.min():.4f} N m", step=(round_ + 1, rounds))
    return _States.concat(visited), np.concatenate(bounds), cur, cur_best


# ----------------------------------------------------------------------------------------------
# the hold certificate


@dataclass(frozen=True)
class HoldCertificate:
    """The hold certificate's result. ``psi_min``: the least last chain element that a checked hold
    reached, relative to 1 + |psi| at its start, over the rows that started it >= 0 (>= -CERT_TOL: every
    checked hold kept its rows' chains >= 0, which the guarantee's induction needs); ``ratio``: the
    largest share of a position row's second-order claim (below) that a hold's loss used (how tight the
    margin's own claim is; above 1 the claim failed there, though psi may still have stayed >= 0);
    ``checks`` the (state, plant, human program, row) holds integrated, ``worst`` the one of psi_min."""

    psi_min: float
    ratio: float
    checks: int
    worst: dict

    @property
    def holds(self) -> bool:
        return self.psi_min >= -CERT_TOL


def _plants(loaded: LoadedModel, rng, limit: int = 16) -> np.ndarray:
    """The plants a hold is checked on: the model, and the corners of the mass box (all of them up to
    ``limit``, else the two uniform ones and random others)."""
    n, r = loaded.model.system.n, loaded.params.uncertainty.masses_rel
    if r == 0.0 or not loaded.model.spec.robot.has_link_dynamics():
        return np.ones((1, n))
    corners = np.array(mass_corners(n, r)) if 2**n <= limit else np.vstack(
        [np.full(n, 1.0 - r), np.full(n, 1.0 + r), 1.0 + r * rng.choice((-1.0, 1.0), (limit - 2, n))])
    return np.vstack([np.ones(n), corners])


def hold_certificate(loaded: LoadedModel, states: _States, tau: float,
                     *, seed: int = 0, substeps: int = CERT_SUBSTEPS) -> HoldCertificate:
    """Integrate the hold (``loaded``'s sample time dt) from each state with the compiled step's input
    held, on the model and the corners of its mass box, under three human programs per hard row i
    (the torque that lowers psi_i fastest at every sub-step, -tau Ld_i / ||Ld_i||; the same direction
    held from x_k; and that direction reversed halfway through the hold), and check that each row's
    last chain element stays >= 0 and, for a position row, keeps

        psi_i(t_k + s) >= psi_i(x_k) + s R_i(x_k, u) - (s^2 / 2) max(0, -Q_i)      for every sub-step s in (0, dt]

    (R: the row's slowest rate, Q: its psi'' bound, :func:`cogsym.symbolic.hold_rows.position_hold_margin`),
    the claim from which psi_i >= 0 over the hold follows. Returns the largest share of that claim a hold
    used."""
    rng = np.random.default_rng(seed)
    model = loaded.model
    n = model.system.n
    pieces = _pieces(loaded)
    hard = pieces.hard
    dt = loaded.params.sim.dt_s
    stepper = _Stepper(loaded)
    K = len(states)
    out = stepper.outputs(states, np.full(K, tau))
    lay = stepper.layout
    u = out[:, slice(lay.outputs["u"][0], lay.outputs["u"][0] + lay.outputs["u"][1])]
    ok = _succeeded(out[:, lay.outputs["status"][0]])
    states, u, K = states.take(np.flatnonzero(ok)), u[ok], int(ok.sum())
    if K == 0:
        return HoldCertificate(0.0, 0.0, 0, {})
    zeros = np.zeros(K)
    rows = loaded.mapped("rows", K)(states.x.T, states.alpha[None, :], states.c_task[None, :], zeros[None, :], tau)
    A = np.asarray(rows[0]).reshape(len(model.derived), model.system.nu, K, order="F")
    b = np.asarray(rows[1])
    hold = loaded.mapped("hold_margin", K)(states.x.T, u.T, states.alpha[None, :], states.c_task[None, :], zeros[None, :], tau, dt)
    nu_sd, nu_unc = np.asarray(hold[0])[hard], np.asarray(hold[1])[hard]
    psi_k, L_k, class_k = (np.asarray(v) for v in Batched(pieces.last, K)(states.x.T, states.alpha[None, :]))
    L_k = L_k.reshape(len(hard), n, K, order="F")
    room = b[hard] - np.einsum("ijk,kj->ik", A[hard], u)  # b - a u (robust to the human), per hard row
    R_k = room - class_k - nu_unc
    psi_plus = np.maximum(psi_k, 0.0)
    nu_1 = nu_sd - np.maximum(0.0, class_k - psi_plus / dt)  # dt / 2 max(0, -Q) of a position row
    position = ~np.asarray(model.speed_rows)[hard]  # the speed rows' claim is their end-of-hold bound: psi alone
    plants = _plants(loaded, rng)
    programs = ("worst", "held", "reversed")
    P = len(plants) * len(programs) * len(hard)
    # every (state, plant, program, row) is a column of one batch
    idx_state = np.repeat(np.arange(K), P)
    combo = np.tile(np.arange(P), K)
    plant_of = combo // (len(programs) * len(hard))
    prog_of = (combo // len(hard)) % len(programs)
    row_of = combo % len(hard)
    C = K * P
    xs = states.x[idx_state].T.copy()  # (nx, C)
    us = u[idx_state].T
    al = states.alpha[idx_state][None, :]
    ct = states.c_task[idx_state][None, :]
    fz = np.zeros((1, C))
    scale = plants[plant_of].T
    L0 = L_k[row_of, :, idx_state]  # (C, n)
    d0 = -tau * L0 / np.maximum(np.linalg.norm(L0, axis=1, keepdims=True), 1e-300)
    xdot = loaded.mapped("plant_xdot", C)
    psi_last = loaded.mapped("psi_last", C)
    cols = np.arange(C)
    # the "worst" program's columns: only their human depends on the state within the hold
    fb = np.flatnonzero(prog_of == 0)
    directions = loaded.mapped("human_directions", len(fb))
    al_fb = al[:, fb]
    m = len(model.derived)

    def human(x, s_frac):
        if tau == 0.0:
            return np.zeros((n, C))
        th = np.where(((prog_of == 2) & (s_frac >= 0.5))[:, None], -d0, d0)
        L = np.asarray(directions(x[:, fb], al_fb)).reshape(m, n, len(fb), order="F")
        L = L[hard[row_of[fb]], :, np.arange(len(fb))]  # (len(fb), n)
        th[fb] = -tau * L / np.maximum(np.linalg.norm(L, axis=1, keepdims=True), 1e-300)
        return th.T

    def f(x, s_frac):
        return np.asarray(xdot(x, us, human(x, s_frac), al, ct, fz, scale))

    h = dt / substeps
    psi0 = psi_k[row_of, idx_state]
    R0, n1 = R_k[row_of, idx_state], nu_1[row_of, idx_state]
    worst_ratio = 0.0
    started = psi0 >= 0.0
    psi_low, low_at = np.inf, -1
    for j, xs in enumerate(hold_path(lambda x, i: f(x, i / substeps), xs, dt, substeps)):
        s = (j + 1) * h
        psi = np.asarray(psi_last(xs, al))[hard[row_of], cols]
        loss = np.where(position[row_of], psi0 + s * R0 - psi - CERT_TOL * (1.0 + np.abs(psi0)), 0.0)
        claim = s * s / dt * n1  # (s^2 / 2) max(0, -Q)
        ratio = np.where(loss > 0, loss / np.maximum(claim, 1e-300), 0.0)
        ratio = np.where((loss > 0) & (n1 <= 0), np.inf, ratio)
        k = int(np.argmax(ratio))
        if ratio[k] > worst_ratio:
            worst_ratio = float(ratio[k])
        rel = np.where(started, psi / (1.0 + np.abs(psi0)), np.inf)
        k = int(np.argmin(rel))
        if rel[k] < psi_low:
            psi_low, low_at = float(rel[k]), k
    worst = {}
    if low_at >= 0:
        i = idx_state[low_at]
        worst = {"x": states.x[i].tolist(), "alpha": float(states.alpha[i]), "u": u[i].tolist(),
                 "row": model.derived[hard[row_of[low_at]]].name, "program": programs[prog_of[low_at]],
                 "mass_scale": plants[plant_of[low_at]].tolist(), "psi_start": float(psi0[low_at])}
    return HoldCertificate(psi_low, worst_ratio, C, worst)


# ----------------------------------------------------------------------------------------------
# the search


def _diagnose(loaded: LoadedModel, states: _States, k: int, tau: float) -> tuple[list, dict]:
    """What limits the envelope at state k just above ``tau``: the hard rows that conflict there and
    whether the torque limit binds (robust_feasibility), as parameters a user can change."""
    from cogsym.control.base import StepInputs
    from cogsym.control.cbf_qp import CbfQpController
    from cogsym.certify.feasibility import robust_feasibility

    above = tau + 2 * float(resolution(tau))
    params = loaded.params
    ctrl = CbfQpController(loaded, tau_h_max=above)
    inp = StepInputs(states.x[k], float(states.alpha[k]), float(states.c_task[k]), 0.0, bool(states.disturbed[k]),
                     states.q_d[k], states.qd_d[k], states.qdd_d[k])
    hard = [d for d in loaded.model.derived if d.barrier.hard]
    names = [d.name for d in hard]

    def verdict(**kw) -> str:
        try:
            return robust_feasibility(ctrl, inp, **kw).verdict
        except ControlError:  # the cutting-plane LP's numerics at the box's far corners
            return "undecided"

    full = verdict()
    conflict = []
    if len(names) > 1:
        conflict = [name for name in names if verdict(without=(name,)) == "feasible"]
    torque = full != "feasible" and verdict(box=False) == "feasible"
    kinds = {d.name: d.barrier.kind for d in hard}
    limited = [f"rows {' + '.join(conflict)}" if conflict else f"rows {', '.join(names)} together"]
    knobs = {"obstacle": "control.class_k_obs", "joint_limit": "control.class_k_joint", "velocity": "control.class_k_v"}
    limited += sorted({knobs[kinds[c]] for c in conflict if kinds[c] in knobs})
    if any(kinds[c] == "velocity" for c in conflict):
        limited.append("safety.v_max_rad_s")
    if torque:
        limited.append("the torque limit (control.tau_r_max_Nm, the motors' efforts)")
    if params.uncertainty.masses_rel > 0:
        limited.append("uncertainty.masses_rel")
    if tau > 0 or full != "feasible":
        limited.append("the human's authority alpha = %.3g" % states.alpha[k])
    witness = {"x": states.x[k].tolist(), "alpha": float(states.alpha[k]), "q_d": states.q_d[k].tolist(),
               "qd_d": states.qd_d[k].tolist(), "qdd_d": states.qdd_d[k].tolist(), "c_task": float(states.c_task[k]),
               "disturbed": bool(states.disturbed[k]), "tau_h_max": tau, "verdict_above": full,
               "conflicting_rows": conflict, "torque_limit_binds": bool(torque)}
    return limited, witness


def compute_envelope(loaded: LoadedModel, settings: Settings | Params | None = None, *,
                     progress: Callable[..., None] | None = None) -> Envelope:
    """The envelope of ``loaded`` run with ``settings`` (:meth:`LoadedModel.with_settings`) at their
    ``sim.dt_s``, searched as their ``envelope`` says (module
    docstring). ``progress(message, step=None)`` hears of each stage, and of each refinement round with
    ``step = (round, rounds)`` (a :class:`cogsym.progress.Stages`)."""
    pieces = _pieces(loaded)
    say = progress or (lambda msg, step=None: None)
    loaded = loaded.with_settings(settings, caller="compute_envelope")
    params = loaded.params
    dt = params.sim.dt_s
    search = params.envelope
    samples, refine_states, refine_rounds = int(search.samples), int(search.refine_states), int(search.refine_rounds)
    rng = np.random.default_rng(int(search.seed))
    stepper = _Stepper(loaded)
    say(f"sampling {samples} states of the operating set")
    states = sample_operating_set(loaded, samples, rng)
    plants = _plants(loaded, np.random.default_rng(int(search.seed)))
    phys = physical_limit(loaded, plants, chain=pieces.chain, joint_box=_joint_box(loaded),
                          seed=int(search.seed))
    sampled = sampled_limit(loaded, plants, chain=pieces.chain, joint_box=_joint_box(loaded),
                            seed=int(search.seed))
    say(phys.sentence())
    say(sampled.sentence())
    if phys.limited:  # its witness is a state of C where no bound above the limit can succeed
        states = _States.concat([states, _with_references(rng, np.array([phys.x]), np.array([phys.alpha]),
                                                          loaded.model.system.n)])
    say(f"searching the bound at {len(states)} states")
    eps = params.authority.eps
    # the worst states of each stratum of alpha (near eps, between, near 1 - eps), whose valleys differ:
    # the ones refined, and the bounds the search needs exactly
    keep = max(refine_states // 3 + 1, HOLD_WORST)
    strata = _strata(states.alpha, eps)
    best = _least_bounds(stepper, states, strata, keep)
    visited = len(states)
    sigma = REFINE_SIGMA
    for round_ in range(refine_rounds):
        if best.min() <= 0.0:  # a state where the step fails at tau = 0: no state can lower the bound further
            say("no refinement: the step fails at a state at 0 N m, so no bound above 0 holds")
            break
        order = [np.flatnonzero(strata == k)[np.argsort(best[strata == k])] for k in range(3)]
        worst = np.concatenate([o[: refine_states // 3 + 1] for o in order])
        moved, _ = _perturb(loaded, pieces, states.take(worst), sigma, rng)
        if len(moved):
            ceiling = np.array([best[o[keep - 1]] if len(o) >= keep else TAU_CAP for o in order])
            moved_strata = _strata(moved.alpha, eps)
            found = _least_bounds(stepper, moved, moved_strata, keep, ceiling)
            states, best = _States.concat([states, moved]), np.concatenate([best, found])
            strata = np.concatenate([strata, moved_strata])
            visited += len(moved)
        say(f"refining the worst states: least bound {best.min():.3f} N m", step=(round_ + 1, refine_rounds))
        sigma *= REFINE_DECAY
    # the hold certificate's worst states: those before the polish, and the valleys' bottoms (not the polish's
    # crowd of near neighbours of a few states)
    cert_states, cert_best = states, best
    if refine_rounds > 0 and best.min() > 0.0:
        polished, found, bottoms, bottom_bounds = _polish(loaded, pieces, stepper, states, best, strata, rng, say,
                                                          min(POLISH_ROUNDS, refine_rounds))
        states, best = _States.concat([states, polished]), np.concatenate([best, found])
        strata = np.concatenate([strata, _strata(polished.alpha, eps)])
        visited += len(polished)
        cert_states, cert_best = _States.concat([cert_states, bottoms]), np.concatenate([cert_best, bottom_bounds])
    tau_env = float(best.min())
    k = int(np.argmin(best))
    limited, witness = _diagnose(loaded, states, k, tau_env)
    for limit in (phys, sampled):  # no bound above either is guaranteed
        if limit.limited and limit.tau_h_max <= tau_env + float(resolution(tau_env)):
            limited = [limit.sentence()] + limited
            tau_env = min(tau_env, limit.tau_h_max)
    witness["tau_star"] = tau_env
    physical = phys.to_dict()
    say(f"hold certificate at {tau_env:.3f} N m")
    worst = cert_states.take(np.argsort(cert_best)[: min(len(cert_best), HOLD_WORST)])
    rand = rng.choice(len(best), size=min(len(best), int(search.hold_states)), replace=False)
    cert = hold_certificate(loaded, _States.concat([worst, states.take(rand)]), tau_env, seed=int(search.seed))
    if not cert.holds:
        w = cert.worst
        rows = ("the hold rows" if params.safety.sampled_data_margin
                else "the paper's rows alone (safety.sampled_data_margin = false)")
        limited = limited + [f"{rows}: a checked hold took row {w['row']} from psi = {w['psi_start']:.3g} to "
                             f"{cert.psi_min:.3g} (relative) under the human {w['program']!r} at alpha = "
                             f"{w['alpha']:.3g} on the plant of link masses x{np.round(w['mass_scale'], 3).tolist()}; "
                             "lower sim.dt_s"]
    return Envelope(model=loaded.model.name, build=loaded.build.source.tag, tau_h_max_guaranteed=round(tau_env, 6),
                    masses_rel=params.uncertainty.masses_rel, dt=dt, limited_by=limited, witness=witness,
                    states=visited, hold_psi_min=cert.psi_min, hold_ratio=cert.ratio, hold_checks=cert.checks,
                    settings=search.to_dict() | {"tau_cap": TAU_CAP, "resolution": RESOLUTION,
                                                   "resolution_rel": RESOLUTION_REL, "resolution_floor": RESOLUTION_FLOOR,
                                                   "version": SEARCH_VERSION},
                    tau_h_max_physical=physical["tau_h_max_physical"], physical=physical,
                    tau_h_max_sampled=sampled.to_dict()["tau_h_max_sampled"], sampled=sampled.to_dict())


# ----------------------------------------------------------------------------------------------
# the cache: one envelope per build, sample time and settings


def envelope_path(loaded: LoadedModel) -> Path:
    """Where the envelope of this build, its settings' sample time and search is kept (beside the builds)."""
    params = loaded.params
    key = json.dumps({"dt": params.sim.dt_s, "envelope": params.envelope.to_dict(), "version": SEARCH_VERSION},
                     sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return Path(loaded.build_dir) / "envelopes" / f"{loaded.build.source.tag}-{digest}.json"


def envelope_for(loaded: LoadedModel, settings: Settings | Params | None = None, *,
                 progress: Callable[..., None] | None = None) -> tuple[Envelope, bool]:
    """The envelope of ``loaded`` (computed, or read from :func:`envelope_path`) and whether it was read.
    Concurrent callers (a campaign's workers) compute it once: the first holds a lock while it does."""
    loaded = loaded.with_settings(settings, caller="envelope_for")
    if (reason := why_no_envelope(loaded)) is not None:
        raise ModelError(reason)
    path = envelope_path(loaded)
    path.parent.mkdir(parents=True, exist_ok=True)
    with locked(path.with_suffix(".lock")):
        if path.is_file():
            try:
                return Envelope(**json.loads(path.read_text())), True
            except (json.JSONDecodeError, TypeError, OSError):
                pass  # a damaged or older record is computed again
        env = compute_envelope(loaded, progress=progress)
        write_text(path, json.dumps(env.to_dict(), indent=1) + "\n")
    return env, False


def default_tau_h_max(env: Envelope | None, params: Params) -> float:
    """The human-torque bound of a run that gives none: with ``safety.tau_h_max_rule = "envelope"``
    the envelope's bound rounded down to two digits (a bound inside it), where it is valid and above 0;
    else ``safety.tau_h_max_Nm``."""
    if (params.safety.tau_h_max_rule == "envelope" and env is not None and env.valid
            and env.tau_h_max_guaranteed > 0):
        return two_digits_down(env.tau_h_max_guaranteed)
    return params.safety.tau_h_max_Nm


def inside_envelope(env: Envelope, params: Params, tau_h_max: float, method: str, mass_scale=None, *,
                    build: str | None = None) -> tuple[bool, str]:
    """Whether a run (of the build ``build``, with ``params``) lies inside the envelope, and if not,
    why (one line)."""
    if method not in ("proposed", "fixed-weight"):
        return False, f"method {method!r} is not the CBF-QP the envelope covers"
    if not env.valid:
        return False, ("the envelope's hold certificate checked no hold" if env.hold_checks == 0 else
                       f"the envelope's hold certificate failed (a row's psi reached {env.hold_psi_min:.3g})") + \
            ": no guarantee"
    if build is not None and build != env.build:
        return False, f"the envelope is of the build {env.build}, the run's is {build}"
    if not math.isclose(env.dt, params.sim.dt_s, rel_tol=1e-12):
        return False, f"the envelope was found at sim.dt_s = {env.dt:g} s, the run's is {params.sim.dt_s:g} s"
    r = env.masses_rel
    if not math.isclose(r, params.uncertainty.masses_rel, rel_tol=1e-12, abs_tol=1e-15):
        return False, (f"the envelope was found for uncertainty.masses_rel = {r:g}, the run's controller "
                       f"declares {params.uncertainty.masses_rel:g}")
    if mass_scale is not None:
        off = max(abs(float(s) - 1.0) for s in mass_scale)
        if off > r + 1e-12:
            return False, (f"the plant's link masses are up to {off:.3g} off the model's, outside the declared box "
                           f"uncertainty.masses_rel = {r:g}")
    if env.tau_h_max_guaranteed <= 0.0:
        return False, (f"the envelope is empty: at a state of the operating set the step meets its rows at no "
                       f"human-torque bound above 0 (limited by {'; '.join(env.limited_by)})")
    if tau_h_max > env.tau_h_max_guaranteed:
        return False, (f"tau_h_max = {tau_h_max:g} N m is above the envelope's {env.tau_h_max_guaranteed:g} N m "
                       f"(limited by {'; '.join(env.limited_by)})")
    return True, f"inside the envelope (guaranteed up to {env.tau_h_max_guaranteed:g} N m)"


__all__ = ["Envelope", "HoldCertificate", "compute_envelope", "default_tau_h_max", "envelope_for",
           "envelope_path", "hold_certificate", "inside_envelope", "sample_operating_set", "why_no_envelope"]
