"""Closed-loop simulation of the augmented system under zero-order hold.

At each sample t_k = k dt (k = 0 .. N-1)::

    alpha_d,k  from (25)-(30) at (A_k, T_k, C(t_k))
    u_k        = controller step at (x_k, alpha_k)            (the method decides alpha_k's law)
    tau_h,k    = the human (cogsym.sim.humans): a series, or the worst case given x_k and u_k
    x_{k+1}    = the plant over dt with u_k, tau_h,k, alpha, C, F_int held: ``sim.substeps`` RK4
                 sub-steps of the model's dynamics (its link masses ``RunSpec.mass_scale``
                 times the model's), every barrier's minimum over them logged (h_substep_min)
    A, T       clipped to [0, 1] after each step (their model domain, Section 2.1)
    alpha_{k+1} = alpha_d,k + (alpha_k - alpha_d,k) exp(-k_alpha dt)  (proposed, no-cbf)
                = fixed_alpha                                      (fixed-weight)

The logged sample k holds the state at t_k and the input applied over [t_k, t_k + dt).

Two loops implement this: ``loop="python"`` (the reference: the controller of
:mod:`cogsym.control.cbf_qp` with clarabel, numpy RK4) and ``loop="compiled"`` (the
whole scenario inside the generated C of :mod:`cogsym.codegen.step`; with the MuJoCo plant
that of :mod:`cogsym.codegen.mujoco_loop`, linked with MuJoCo's C library); ``"auto"`` takes
the compiled loop whenever the model supports it (compiled backend, quadratic
slack penalty). Both return the same arrays; ``meta["loop"]`` says which ran.
In the compiled loop ``solve_time_s`` is NaN (steps are not timed one by one).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cogsym.codegen.step import supports_fast_loop
from cogsym.compile.runtime import LoadedModel
from cogsym.control.authority import Authority
from cogsym.control.base import Controller
from cogsym.control.cbf_qp import METHODS, CbfQpController
from cogsym.control.mpc.controller import MpcController
from cogsym.declare.params import Params, Settings, check_tau_h_max, largest_stable_dt
from cogsym.errors import BuildError, ControlError, ParameterError
from cogsym.sim.compiled_loop import run_compiled
from cogsym.sim.loop import ClosedLoop, Signals
from cogsym.sim.humans import FEEDBACK_HUMANS, WorstCaseHuman, check_human, human_series
from cogsym.sim.plants import ModelPlant, check_mass_scale, mass_factors
from cogsym.sim.references import Reference, reference_for
from cogsym.sim.scenarios import Scenario
from cogsym.sim.trajectory import Trajectory


@dataclass(frozen=True)
class RunSpec:
    """What to simulate: a scenario, a method, the human-torque bound, the seed, the human
    family (:mod:`cogsym.sim.humans`) and the plant's link masses relative to the model's
    (``mass_scale``, one factor per link; None: the model's own), and which plant integrates
    the arm: ``"model"`` (the model's own dynamics, RK4: :class:`~cogsym.sim.plants.ModelPlant`)
    or ``"mujoco"`` (MuJoCo's, from the URDF: :class:`~cogsym.sim.mujoco_plant.MujocoPlant` in
    the Python loop, :class:`~cogsym.sim.mujoco_loop.MujocoLoop` in the compiled one)."""

    scenario: str = "disturbance"
    method: str = "proposed"
    tau_h_max: float | None = None  # None: the settings' tau_h_max_Nm
    seed: int = 0
    human: str = "sine"
    mass_scale: tuple | None = None
    plant: str = "model"

    def __post_init__(self) -> None:
        check_human(self.human)
        if self.plant not in PLANTS:
            raise ParameterError(f"plant = {self.plant!r} (--plant): expected one of {', '.join(PLANTS)}")
        if self.mass_scale is not None:
            object.__setattr__(self, "mass_scale", mass_factors(self.mass_scale))
        if self.method not in SIM_METHODS:
            raise ParameterError(f"method = {self.method!r}: expected one of {', '.join(SIM_METHODS)}")
        if self.tau_h_max is not None and (why := check_tau_h_max(self.tau_h_max)) is not None:
            raise ParameterError(f"tau_h_max = {self.tau_h_max!r} (--tau-h-max): {why}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ParameterError(f"seed = {self.seed!r} (--seed): expected an integer >= 0")

    def label(self) -> str:
        human = "" if self.human == "sine" else f"_{self.human}"
        plant = "" if self.mass_scale is None else "_masses" + "x".join(f"{v:g}" for v in self.mass_scale)
        engine = "" if self.plant == "model" else f"_{self.plant}"
        return f"{self.scenario}_{self.method}_tau{self.tau_h_max:g}_seed{self.seed}{human}{plant}{engine}"


LOOPS = ("auto", "compiled", "python")
#: the plants a run can use (RunSpec.plant)
PLANTS = ("model", "mujoco")
#: the CBF-QP methods and the MPC of problem (15), converged and by real-time iteration
#: (cogsym.control.mpc; Python loop only)
MPC_METHODS = ("mpc", "mpc-rti")
SIM_METHODS = METHODS + MPC_METHODS
def resolve_loop(loaded: LoadedModel, loop: str, method: str = "proposed") -> str:
    """``"auto"`` -> ``"compiled"`` when the model's fast loop is available for ``method``, else ``"python"``."""
    if loop not in LOOPS:
        raise ParameterError(f"loop = {loop!r}: expected one of {', '.join(LOOPS)}")
    available = loaded.backend == "c" and supports_fast_loop(loaded.model) and method in METHODS
    if loop == "auto":
        return "compiled" if available else "python"
    if loop == "compiled" and method not in METHODS:
        raise ParameterError(f"method {method!r} runs in the Python loop only (--loop python)")
    return loop


def simulate(
    loaded: LoadedModel,
    settings: Settings | Params | None,
    run: RunSpec,
    *,
    loop: str = "auto",
    progress: Callable[[int, int], None] | None = None,
    controller: Controller | None = None,
    plant=None,
    envelope=None,
) -> Trajectory:
    """Simulate one run of ``loaded`` with ``settings`` (run-time :class:`~cogsym.declare.params.Settings`
    or parameters whose compiled half is the build's, :meth:`LoadedModel.with_settings`; None: the
    model's own); returns its :class:`~cogsym.sim.trajectory.Trajectory`.

    ``loop="compiled"`` runs controller and plant in generated C (the MuJoCo plant through
    MuJoCo's C API: :class:`~cogsym.sim.mujoco_loop.MujocoLoop`); the Python loop takes
    any ``controller`` (default: :func:`make_controller` for ``run.method``) and any
    ``plant`` (default: :class:`~cogsym.sim.plants.ModelPlant` with ``run.mass_scale``).
    With ``envelope`` (:class:`cogsym.certify.envelope.Envelope` of the model), the trajectory's
    metadata records whether the run lay inside it (``inside_envelope``, ``envelope_tau_h_max_Nm``,
    ``envelope_reason``; a controller or plant of one's own, the MuJoCo plant or the MPC is not inside)."""
    if (controller is not None or plant is not None) and loop == "compiled":
        raise ParameterError("a controller or plant of your own runs in the Python loop: pass loop='python'")
    if plant is not None and (run.mass_scale is not None or run.plant != "model"):
        raise ParameterError("give the plant either as run.mass_scale / run.plant or as a plant of your own, not both")
    own = controller is not None or plant is not None
    mujoco_plant = mujoco_loop = None
    if run.plant == "mujoco":
        from cogsym.sim.mujoco_plant import MujocoPlant

        mujoco_plant = MujocoPlant(loaded, run.mass_scale)
    if controller is not None or plant is not None:
        loop = "python"
    loaded = loaded.with_settings(settings, caller="simulate")
    params = loaded.params
    run = dataclasses.replace(run, tau_h_max=params.settings.bound(run.tau_h_max))
    check_mass_scale(loaded, run.mass_scale)
    substeps = int(params.sim.substeps)
    requested, loop = loop, resolve_loop(loaded, loop, run.method)
    if mujoco_plant is not None:
        mujoco_loop, loop = _mujoco_loop(loaded, mujoco_plant, requested, loop)
        plant = mujoco_plant if mujoco_loop is None else None
    scen = Scenario.named(run.scenario, params)
    n = loaded.model.system.n
    dt = params.sim.dt_s
    N = int(round(params.sim.T_total_s / dt))
    t = np.arange(N) * dt
    ref = reference_for(loaded, t)
    c_task, f_int, disturbed = scen.signals(t)
    tau_h = human_series(run.human, params, t, n, run.tau_h_max, run.seed)
    auth = Authority(params.authority, params.cognitive)
    x0, alpha0 = initial_state(params, ref, c_task[0], run.method)
    signals = Signals(reference=ref, c_task=c_task, f_int=f_int, disturbed=disturbed, tau_h=tau_h)
    extra: dict = {} if mujoco_loop is None else {"mujoco_loop_build": mujoco_loop.library.tag}
    t0 = time.perf_counter()
    if loop == "compiled":
        if mujoco_loop is not None:
            result = mujoco_loop.run(run, dt, substeps, x0, alpha0, signals)
        else:
            result = run_compiled(loaded, run, dt, substeps, x0, alpha0, signals)
        result.arrays["alpha"] = np.concatenate([[alpha0], result.arrays.pop("alpha_next")[:-1]])
        if progress is not None:
            progress(N, N)
    else:
        extra_samples = int(params.mpc.horizon) * max(1, int(round(params.mpc.dt_s / dt))) + 1
        long_ref = reference_for(loaded, np.arange(N + extra_samples) * dt) if run.method in MPC_METHODS else ref
        t_build = time.perf_counter()
        ctrl = controller or make_controller(loaded, run, long_ref)
        extra = controller_meta(ctrl, time.perf_counter() - t_build)
        closed = ClosedLoop(
            controller=ctrl, plant=plant if plant is not None else ModelPlant(loaded, run.mass_scale), authority=auth,
            method=run.method, x0=x0, alpha0=alpha0, signals=signals, dt=dt, rows=len(loaded.model.derived),
            substeps=substeps, human=WorstCaseHuman(loaded, run.tau_h_max) if run.human in FEEDBACK_HUMANS else None,
            barriers=loaded["barriers"].bind())
        t0 = time.perf_counter()
        result = closed.run(progress)
    wall = time.perf_counter() - t0
    if result.diverged_at is not None:
        raise ControlError(explain_divergence(loaded, run, loop, result.arrays, result.diverged_at))
    tr = _trajectory(loaded, run, t, ref, c_task, f_int, disturbed, result.arrays, auth)
    tr.meta |= {"loop": loop, "loop_wall_s": wall} | extra
    if envelope is not None:
        tr.meta |= envelope_meta(envelope, params, run, build=loaded.build.source.tag, custom=own)
    return tr


def _mujoco_loop(loaded: LoadedModel, plant, requested: str, loop: str):
    """(the compiled MuJoCo loop or None for the Python loop, the loop) of the MuJoCo plant ``plant``
    and the ``loop`` resolved from the ``requested`` one: the compiled loop when resolved so, except
    that "auto" takes the Python loop (with a warning) when MuJoCo's C library cannot be found or
    the loop's library cannot be built."""
    if loop != "compiled":
        return None, loop
    from cogsym.codegen.mujoco_loop import mujoco_c_library
    from cogsym.sim.mujoco_loop import MujocoLoop

    try:
        mujoco_c_library()
        return MujocoLoop(loaded, plant), "compiled"
    except (ParameterError, BuildError) as exc:  # no libmujoco, or its loop library did not build
        if requested == "compiled":
            raise
        logging.getLogger(__name__).warning("the MuJoCo plant runs in the Python loop: %s", exc)
        return None, "python"


def envelope_meta(envelope, params: Params, run: RunSpec, *, build: str | None = None, custom: bool = False) -> dict:
    """The trajectory's record of whether ``run`` (of the build ``build``) lies inside ``envelope``."""
    from cogsym.certify.envelope import inside_envelope

    inside, why = inside_envelope(envelope, params, run.tau_h_max, run.method, run.mass_scale, build=build)
    if custom:
        inside, why = False, "a controller or plant of one's own: the envelope does not cover it"
    elif run.plant != "model":
        inside, why = False, (f"the {run.plant} plant: the envelope's holds were checked on cogsym's own plant "
                              "(plant_xdot), not on it")
    return {"inside_envelope": inside, "envelope_tau_h_max_Nm": envelope.tau_h_max_guaranteed, "envelope_reason": why}


def initial_state(params: Params, ref: Reference, c_task0: float, method: str = "proposed") -> tuple[np.ndarray, float]:
    """Where a run starts: x0 = [q_d(0), qd_d(0), A_init, T_init] and the first authority alpha0
    (``authority.fixed_alpha`` for "fixed-weight", else the authority law's alpha_d at x0)."""
    A0, T0 = params.scenario.A_init, params.scenario.T_init
    x0 = np.concatenate([ref.q_d[0], ref.qd_d[0], [A0, T0]])
    if method == "fixed-weight":
        return x0, params.authority.fixed_alpha
    return x0, Authority(params.authority, params.cognitive).target(A0, T0, c_task0).alpha_d


def make_controller(loaded: LoadedModel, run: RunSpec, reference: Reference) -> Controller:
    """The reference loop's controller for ``run.method``: the CBF-QP with clarabel, or the MPC,
    converged or by real-time iteration (which reads the reference past the last sample, up to its horizon)."""
    if run.method in MPC_METHODS:
        return MpcController(loaded, reference=reference, tau_h_max=run.tau_h_max, rti=run.method == "mpc-rti")
    return CbfQpController(loaded, method=run.method, tau_h_max=run.tau_h_max)


def explain_divergence(loaded: LoadedModel, run: RunSpec, loop: str, log: dict, k: int) -> str:
    """The message of a run whose state became non-finite during step ``k``: where, what the
    last finite sample looked like, and which of the given parameters are likely causes."""
    params = loaded.params
    n, dt = loaded.model.system.n, params.sim.dt_s
    x, u = log["x"][k], log["u"][k]
    with np.errstate(all="ignore"):
        qd_max, tau_max = float(np.max(np.abs(x[n : 2 * n]))), float(np.max(np.abs(u[:n])))
    msg = (f"{run.label()}: the state became non-finite during step {k} (t = {k * dt:.2f} -> {(k + 1) * dt:.2f} s, "
           f"{loop} loop). At its start: max |qd| = {qd_max:.3g} rad/s, max |tau_r| = {tau_max:.3g} N m, "
           f"{int(np.sum(log['fallback'][: k + 1]))} fallback step(s) so far.")
    fast = np.flatnonzero(np.max(np.abs(log["x"][: k + 1, n : 2 * n]), axis=1) > 10 * params.safety.v_max_rad_s)
    if fast.size:
        msg += (f" |qd| first exceeded 10 v_max = {10 * params.safety.v_max_rad_s:g} rad/s at t = {fast[0] * dt:.2f} s "
                "(the divergence started there).")
    c = params.control
    hints = []
    dt_max = largest_stable_dt(c.Kp, c.Kd)
    if dt > 0.5 * dt_max:
        hints.append(f"sim.dt_s = {dt:g} s is more than half the largest dt at which the computed-torque loop with "
                     f"control.Kp = {c.Kp:g}, control.Kd = {c.Kd:g} is stable ({dt_max:.3g} s): lower sim.dt_s or the gains")
    gains = {"control.class_k_obs": max(c.class_k_obs), "control.class_k_v": c.class_k_v, "control.class_k_A": c.class_k_A}
    name, k_max = max(gains.items(), key=lambda kv: kv[1])
    if k_max * dt > 0.5:
        hints.append(f"{name} = {k_max:g} with sim.dt_s = {dt:g} s (k dt = {k_max * dt:.2g} > 0.5): a barrier condition "
                     "held over one sample overshoots; lower the class-K gain or sim.dt_s")
    G0 = loaded["kinematics"](x=np.zeros(loaded.model.system.nx))["G"]
    tau_g = float(np.max(np.abs(G0)))
    if tau_g > 0 and run.tau_h_max > tau_g:
        hints.append(f"the human-torque bound {run.tau_h_max:g} N m (--tau-h-max / safety.tau_h_max_Nm) is "
                     f"{run.tau_h_max / tau_g:.3g} x the arm's largest gravity torque at q = 0 ({tau_g:.3g} N m): the "
                     "robust margins delta = ||L_d psi|| tau_h_max grow with it and ask for torques that one RK4 step "
                     "cannot integrate; lower the bound, or limit the robot's torque with control.tau_r_max_Nm")
    if params.safety.v_max_rad_s * dt > 1.0:
        hints.append(f"safety.v_max_rad_s = {params.safety.v_max_rad_s:g} allows more than 1 rad per sample of {dt:g} s")
    if hints:
        return msg + " Likely causes:\n  - " + "\n  - ".join(hints)
    return msg + (" No parameter given stands out; rerun with --loop python and inspect the steps before it "
                  "(qp_status, slack) in the trajectory.")


def controller_meta(ctrl: Controller, build_s: float) -> dict:
    """What the trajectory records about the controller (the MPC's solver and oracle, and whether its
    input was filtered by the CBF-QP)."""
    if not isinstance(ctrl, MpcController):
        return {}
    lib = ctrl.mpc.library
    return {"mpc_build_s": build_s, "mpc_build": lib.tag if lib else None, "mpc_build_reused": lib.reused if lib else None,
            "mpc_solver": ctrl.mpc.solver_name, "mpc_horizon": ctrl.mpc.N, "mpc_obstacle_margin_m": ctrl.mpc.margin,
            "mpc_safety_filter": ctrl.filtered}


def _trajectory(loaded, run, t, ref, c_task, f_int, disturbed, log, auth) -> Trajectory:
    params = loaded.params
    n = loaded.model.system.n
    names = list(loaded.model.barrier_names)
    X, U, H, Dl = log["x"], log["u"], log["h"], log["delta"]
    kinds = [d.barrier.kind for d in loaded.model.derived]
    obs = [i for i, kind in enumerate(kinds) if kind == "obstacle"]
    nan = np.full(len(t), np.nan)

    def col(values, kind):
        """The first barrier of ``kind``'s column of ``values`` (NaN if the model has none)."""
        return values[:, kinds.index(kind)] if kind in kinds else nan

    Hs = log["h_substep_min"]
    if obs:
        worst = np.array(obs)[np.argmin(H[:, obs], axis=1)]
        h_obs, delta_obs = H[np.arange(len(t)), worst], Dl[np.arange(len(t)), worst]
        h_obs_sub = np.min(Hs[:, obs], axis=1)
    else:
        h_obs, delta_obs, h_obs_sub = nan, nan, nan
    arrays = {
        "t": t, "q": X[:, :n], "qd": X[:, n : 2 * n], "A": X[:, 2 * n], "T": X[:, 2 * n + 1],
        "alpha": log["alpha"], "alpha_d": log["alpha_d"], "alpha_cog": log["alpha_cog"], "P": log["P"], "sigma": log["sigma"],
        "alpha_dot": (np.zeros(len(t)) if run.method == "fixed-weight" else auth.rate(log["alpha"], log["alpha_d"])),
        "tau_r": U[:, :n], "u_A": U[:, n], "tau_h": log["tau_h"], "u_nom": log["u_nom"],
        "h_obs": h_obs, "h_v": col(H, "velocity"), "h_A": col(H, "attention"),
        "h_obs_substep_min": h_obs_sub, "h_v_substep_min": col(Hs, "velocity"), "h_substep_min": Hs,
        "margin_sd": log["margin_sd"], "margin_unc": log["margin_unc"],
        "delta_obs": delta_obs, "delta_v": col(Dl, "velocity"),
        "slack": log["slack"], "residual": log["residual"], "h": H, "delta": Dl,
        "rows_A": log["rows_A"], "rows_b": log["rows_b"],
        "q_d": ref.q_d, "qd_d": ref.qd_d, "qdd_d": ref.qdd_d, "p": log["p"], "p_d": ref.p_d,
        "c_task": c_task, "f_int": f_int, "disturbed": disturbed,
        "status": log["status"], "qp_status": log["qp_status"], "qp_iterations": log["qp_iterations"],
        "solve_time_s": log["solve_time_s"], "fallback": log["fallback"],
    }
    meta = {
        "model": loaded.model.name,
        "backend": loaded.backend,
        "build": loaded.build.source.tag if loaded.build else None,
        "label": run.label(),
        "scenario": run.scenario,
        "method": run.method,
        "tau_h_max_Nm": run.tau_h_max,
        "seed": run.seed,
        "human": run.human,
        "mass_scale": list(run.mass_scale) if run.mass_scale is not None else None,
        "plant": run.plant,
        "substeps": int(params.sim.substeps),
        "sampled_data_margin": params.safety.sampled_data_margin,
        "masses_rel": params.uncertainty.masses_rel,
        "dt_s": params.sim.dt_s,
        "barriers": names,
        "hard": [bool(d.barrier.hard) for d in loaded.model.derived],
        "barrier_kinds": kinds,
        # what the replay draws (cogsym view): the arm, and the control sphere of each obstacle row
        "robot": loaded.model.spec.robot.describe(),
        "control_spheres": [{"barrier": d.name, **dataclasses.asdict(d.barrier.sphere)}
                            for d in loaded.model.derived if d.barrier.sphere is not None],
        "slack_penalty": params.control.slack_penalty,
        "params": params.to_dict(),
        "dtypes": {k: str(np.asarray(v).dtype) for k, v in arrays.items()},
    }
    return Trajectory(arrays, meta)
