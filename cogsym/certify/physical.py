"""The physical limit: a human-torque bound above which no controller keeps the arm safe.

Take a state at rest (qd = 0) on the boundary of a hard position barrier, h_i(q) = 0, with every
other hard barrier's chain >= 0 (a state of the operating set C of :mod:`cogsym.certify.envelope`).
There h_i' = c qd = 0, c = dh_i/dq, and for a plant p (its mass matrix M_p, its gravity G_p: the
bias at rest)

    h_i'' = w ((1 - alpha) tau_r + alpha tau_h - G_p),        w = c M_p^-1.

The motors apply |(1 - alpha) tau_r,k| <= T_k(alpha) (``control.tau_r_max_Nm`` times 1 - alpha with
``safety.correction_authority = "scaled"``, itself with "full", and the motors' own limits:
:meth:`cogsym.symbolic.model.Model.tau_r_max`); the human any
||tau_h|| <= tau_bar. The two enter h_i'' separately, so whatever the order of play

    max over tau_r of min over tau_h of h_i''  =  sum_k |w_k| T_k(alpha) - w G_p - alpha tau_bar ||w||.

Where that is negative, every input held against the worst human makes h_i'' < 0 at h_i = h_i' = 0:
the barrier crosses zero at once, whatever the controller. So no controller keeps every hard barrier
>= 0 from every state of C for every plant of the box and every human of the ball when

    tau_bar > tau_phys = (sum_k |w_k| T_k(alpha) - w G_p) / (alpha ||w||)   (0 when the numerator is < 0),

at any such state. tau_phys falls as alpha grows (T_k does not grow, alpha ||w|| does), so the states
are taken at alpha = 1 - eps. :func:`physical_limit` searches them: for each hard barrier of relative
degree 2 whose h depends on the joint angles alone, angles drawn in the joint box and moved onto
h_i = 0 by Newton steps along dh_i/dq, kept where every hard chain is >= 0 at rest; on the model and
the mass box's plants. Every state it reports is a witness: the least it finds is an upper bound of
what any controller can guarantee (a search that visits more states can only lower it).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs
import numpy as np

from cogsym.compile.runtime import Batched
from cogsym.symbolic.hold_rows import speed_form

#: how close to h_i = 0 a boundary state is taken to lie (|h_i|, in h_i's units)
ON_BOUNDARY_TOL = 1e-10
#: Newton steps onto h_i = 0
NEWTON_STEPS = 30
#: the least chain value a boundary state may have in the other rows (round-off of the projection)
CHAIN_TOL = 1e-9


class _Limit:
    """A human-torque bound no controller exceeds, ``tau_h_max`` (N m; inf when nothing limits it)."""

    @property
    def limited(self) -> bool:
        """Whether the bound is finite."""
        return bool(np.isfinite(self.tau_h_max))


@dataclass(frozen=True)
class PhysicalLimit(_Limit):
    """What :func:`physical_limit` found: ``tau_h_max`` (N m; inf when no torque is limited), at the
    witness state ``x`` (at rest on ``barrier``'s boundary) and authority ``alpha`` on the plant of
    ``mass_scale``; there, in units of h_i'' (per s^2), the motors' best ``motors`` = sum |w_k| T_k,
    gravity's ``gravity`` = -w G_p, and the human's ``human_per_Nm`` = alpha ||w||, per N m of its bound."""

    tau_h_max: float
    barrier: str
    x: tuple
    alpha: float
    mass_scale: tuple
    motors: float
    gravity: float
    human_per_Nm: float
    states: int

    def sentence(self) -> str:
        """The limit in one line: what sets it, where."""
        if not self.limited:
            return "no physical limit: no torque is limited (control.tau_r_max_Nm = inf and no motor limits)"
        plant = ("the model" if all(s == 1.0 for s in self.mass_scale)
                 else "the plant with link masses x" + ", ".join(f"{s:.3g}" for s in self.mass_scale))
        if self.tau_h_max <= 0.0:
            return (f"physical limit 0 N m: at alpha = {self.alpha:.3g} the motors cannot keep {self.barrier} >= 0 "
                    f"against gravity on {plant} even with no human torque (at rest on its boundary: the motors' "
                    f"best h'' {self.motors:.4g}, gravity's {self.gravity:+.4g})")
        return (f"physical limit {self.tau_h_max:.4g} N m: above it no controller keeps {self.barrier} >= 0 at "
                f"alpha = {self.alpha:.3g} on {plant} (at rest on its boundary: the motors' best h'' "
                f"{self.motors:.4g}, gravity's {self.gravity:+.4g}, the human's {self.human_per_Nm:.4g} per N m)")

    def to_dict(self) -> dict:
        return {"tau_h_max_physical": self.tau_h_max if self.limited else None, "barrier": self.barrier, "x": list(self.x),
                "alpha": self.alpha, "mass_scale": list(self.mass_scale), "motors": self.motors,
                "gravity": self.gravity, "human_per_Nm": self.human_per_Nm, "states": self.states,
                "sentence": self.sentence()}


def _rest_states(system, Q: np.ndarray, chain: cs.Function, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """The states at rest at the angles Q (count, n), attention and trust at 0.5 (inside [0, 1]: no hard row
    depends on them), and which lie in C: every hard chain element ``chain`` >= 0 at ``alpha`` (to CHAIN_TOL)."""
    n = system.n
    x = np.zeros((len(Q), system.nx))
    x[:, :n] = Q
    x[:, 2 * n:] = 0.5
    inside = np.all(np.asarray(Batched(chain, len(Q))(x.T, np.full((1, len(Q)), alpha))) >= -CHAIN_TOL, axis=0)
    return x, inside


def _position_barriers(model) -> list:
    """The hard barriers of relative degree 2 whose h depends on the joint angles alone."""
    system = model.system
    out = []
    for d in model.derived:
        if (d.barrier.hard and d.relative_degree == 2 and not cs.depends_on(d.h, system.qd)
                and not cs.depends_on(d.h, system.x[2 * system.n:])):
            out.append(d)
    return out


def _boundary(model, d, q0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The angles q0 (count, n) moved onto h = 0 of barrier d by Newton steps along dh/dq (the least
    change per step), and dh/dq there; only the rows that landed there inside the joint box."""
    q = model.system.q
    f = Batched(cs.Function("h_grad", [q], [d.h, cs.gradient(d.h, q)]), len(q0))
    Q = q0.copy()
    for _ in range(NEWTON_STEPS):
        h, g = (np.asarray(o) for o in f(Q.T))
        h, g = h.ravel(), g.T
        Q = Q - (h / np.maximum(np.sum(g * g, axis=1), 1e-300))[:, None] * g
    h, g = (np.asarray(o) for o in f(Q.T))
    ok = (np.abs(h.ravel()) <= ON_BOUNDARY_TOL) & np.all((Q >= lo) & (Q <= hi), axis=1)
    return Q[ok], g.T[ok]


def physical_limit(loaded, plants: np.ndarray, *, chain: cs.Function, joint_box: tuple,
                   samples: int = 400, seed: int = 0) -> PhysicalLimit:
    """The physical limit of the module docstring over ``samples`` boundary states per barrier and the
    ``plants`` (rows of link-mass factors). ``chain`` (x, alpha -> every hard chain element) and
    ``joint_box`` ((lo, hi)) are the envelope's (:mod:`cogsym.certify.envelope`)."""
    model = loaded.model
    system = model.system
    n = system.n
    alpha = 1.0 - loaded.params.authority.eps
    T = (1.0 - alpha) * np.asarray(model.tau_r_max(alpha), float)
    barriers = _position_barriers(model)
    none = PhysicalLimit(float("inf"), "", (), alpha, tuple(np.ones(n)), 0.0, 0.0, 0.0, 0)
    if not np.any(np.isfinite(T)) or not barriers:
        return none
    rng = np.random.default_rng(seed)
    lo, hi = joint_box
    xs, grads, names = [], [], []
    for d in barriers:
        Q, C = _boundary(model, d, rng.uniform(lo, hi, (samples, n)), lo, hi)
        if not len(Q):
            continue
        x, inside = _rest_states(system, Q, chain, alpha)
        xs.append(x[inside])
        grads.append(C[inside])
        names += [d.name] * int(inside.sum())
    if not names:
        return none
    X, C = np.vstack(xs), np.vstack(grads)
    count = len(X)
    xdot = loaded.mapped("plant_xdot", count * (n + 1))
    best = None
    for scale in plants:
        Minv, G = _rest_dynamics(xdot, X, alpha, scale, system)
        w = np.einsum("ci,cij->cj", C, Minv)
        motors = np.where(np.abs(w) > 0.0, np.abs(w) * T, 0.0).sum(axis=1)  # 0 inf = 0: a joint w does not move
        gravity = -np.einsum("ci,ci->c", w, G)
        human = alpha * np.linalg.norm(w, axis=1)
        tau = np.maximum(0.0, (motors + gravity) / np.maximum(human, 1e-300))
        k = int(np.argmin(tau))
        if best is None or tau[k] < best.tau_h_max:
            best = PhysicalLimit(float(tau[k]), names[k], tuple(float(v) for v in X[k]), alpha,
                                 tuple(float(s) for s in scale), float(motors[k]), float(gravity[k]), float(human[k]),
                                 count)
    return best


@dataclass(frozen=True)
class SampledLimit(_Limit):
    """What :func:`sampled_limit` found: ``tau_h_max`` (N m; inf when no hard speed barrier has the form
    c - qd' W qd) at the joint angles ``q``, authority ``alpha`` and plant ``mass_scale``, for the hold ``dt``;
    ``barrier`` the speed barrier, ``joint`` the joint the worst human torque mostly acts on, ``per_Nm`` the
    speed spread one N m of it opens over a hold, alpha dt sigma_max(S M_p^-1), in units of the speed set's
    half-width sqrt(c)."""

    tau_h_max: float
    barrier: str
    q: tuple
    alpha: float
    mass_scale: tuple
    dt: float
    joint: str
    per_Nm: float
    states: int

    def sentence(self) -> str:
        """The limit in one line: what sets it, where."""
        if not self.limited:
            return "no sampled-data limit: no hard speed barrier of the form c - qd' W qd"
        return (f"sampled-data limit {self.tau_h_max:.4g} N m: above it a human torque held over one hold of "
                f"{self.dt:g} s (on {self.joint} mostly, at alpha = {self.alpha:.3g}) moves the joint speeds by more "
                f"than the whole width of {self.barrier}'s set, whatever input is held (to first order in dt)")

    def to_dict(self) -> dict:
        return {"tau_h_max_sampled": self.tau_h_max if self.limited else None, "barrier": self.barrier,
                "q": list(self.q), "alpha": self.alpha, "mass_scale": list(self.mass_scale), "dt": self.dt,
                "joint": self.joint, "per_Nm": self.per_Nm, "states": self.states, "sentence": self.sentence()}


def sampled_limit(loaded, plants: np.ndarray, *, chain: cs.Function, joint_box: tuple,
                  samples: int = 400, seed: int = 0) -> SampledLimit:
    """The human-torque bound above which no controller sampled at dt keeps a speed barrier
    h = c - qd' W qd >= 0 (S = W^1/2: the set ||S qd|| <= sqrt(c), of width 2 sqrt(c) in every direction of S qd).

    From any state, with any input held over [t_k, t_k + dt], two humans +tau and -tau (constant, ||tau|| =
    tau_bar) end the hold at speeds whose difference is 2 alpha dt M_p^-1 tau + O(dt^2) (the human enters qdd as
    alpha M_p^-1 tau_h; the held input and the state's motion give both the same first-order change). Both lie
    in the set only if 2 alpha dt ||S M_p^-1 tau|| <= 2 sqrt(c); with tau along the top right singular vector of
    S M_p^-1, no input keeps both in once

        tau_bar > tau_sd = sqrt(c) / (alpha dt sigma_max(S M_p^-1(q))),

    so no controller keeps h >= 0 against every human of the ball from such a state (to first order in dt).
    It is searched over ``samples`` seeded states at rest in the joint box inside C (``chain`` >= 0),
    ``plants`` and alpha = 1 - eps (tau_sd falls as alpha grows); the least is reported."""
    model = loaded.model
    system = model.system
    n = system.n
    alpha = 1.0 - loaded.params.authority.eps
    dt = loaded.params.sim.dt_s
    speeds = [(d, f) for d in model.derived if d.barrier.hard and d.barrier.kind == "velocity"
              for f in [speed_form(d, system)] if f is not None]
    none = SampledLimit(float("inf"), "", (), alpha, tuple(np.ones(n)), dt, "", 0.0, 0)
    if not speeds:
        return none
    lo, hi = joint_box
    rng = np.random.default_rng(seed)
    x, inside = _rest_states(system, rng.uniform(lo, hi, (samples, n)), chain, alpha)
    X = x[inside]
    if not len(X):
        return none
    xdot = loaded.mapped("plant_xdot", len(X) * (n + 1))
    names = getattr(model.spec.robot, "joints", None) or [f"joint {k}" for k in range(n)]
    best = none
    for scale in plants:
        Minv, _ = _rest_dynamics(xdot, X, alpha, scale, system)
        for d, form in speeds:
            _, sv, Vt = np.linalg.svd(form.S[None] @ Minv)
            per_Nm = alpha * dt * sv[:, 0] / np.sqrt(form.c)
            k = int(np.argmax(per_Nm))
            if 1.0 / per_Nm[k] < best.tau_h_max:
                best = SampledLimit(float(1.0 / per_Nm[k]), d.name, tuple(float(v) for v in X[k, :n]), alpha,
                                    tuple(float(v) for v in scale), dt, str(names[int(np.argmax(np.abs(Vt[k, 0])))]),
                                    float(per_Nm[k]), len(X))
    return best


def _rest_dynamics(xdot: cs.Function, X: np.ndarray, alpha: float, scale: np.ndarray, system):
    """M_p^-1 (count, n, n) and G_p (count, n) of the plant ``scale`` at the rest states X, read from
    plant_xdot (qdd is affine in the human torque: its value at tau_h = 0 is -M_p^-1 G_p, and each unit
    human torque e_k adds alpha M_p^-1 e_k)."""
    count, n = len(X), system.n
    nu = system.u.shape[0]
    reps = n + 1
    x = np.repeat(X, reps, axis=0)
    tau_h = np.zeros((count * reps, n))
    for k in range(n):
        tau_h[k + 1 :: reps, k] = 1.0
    out = np.asarray(xdot(x.T, np.zeros((nu, count * reps)), tau_h.T, np.full((1, count * reps), alpha),
                          np.zeros((1, count * reps)), np.zeros((1, count * reps)),
                          np.repeat(np.asarray(scale, float)[:, None], count * reps, axis=1)))
    qdd = out[n : 2 * n].T.reshape(count, reps, n)
    base = qdd[:, 0]
    Minv = np.transpose(qdd[:, 1:] - base[:, None, :], (0, 2, 1)) / alpha  # column k: M^-1 e_k
    G = -np.linalg.solve(Minv, base[..., None])[..., 0]
    return Minv, G
