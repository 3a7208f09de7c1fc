"""How cogsym scales from the paper's 2-link arm to real arms: one run, every model in turn.

Per model (paper_2link, planar_3link, ur5, panda; each with its registered defaults):

    derive     build_model: the declarations differentiated into every named Function
    generate   the C sources of the Functions and the fast loop (no compiling)
    compile    cc of those sources into the model's library (a fresh build directory)
    step       <m>_step timed inside C (clock_gettime per call), at the states of one proposed
               closed-loop run (disturbance scenario, seed 0): median and p99 over every call
    python     FastStep.step(StepInputs) from Python at the same states: median and p99
    mpc        the MPC of (15), horizon N = 20, with the model's own Hessian (mpc.hessian: exact for
               the planar arms, Gauss-Newton for the URDF arms) or the one ``--mpc-hessian`` names:
               the oracle's build time, and the median / p99 solve time replayed at the closed loop's
               first --mpc-states states, in a child process stopped after --mpc-timeout seconds
               (then reported as null, "timeout"); the instructions of its stage Jacobian (nlp_jac_g's)
               and stage adjoint (the gradient of the Lagrangian in nlp_hess_l)
    rti        the same MPC by real-time iteration (cogsym.control.mpc.rti), one per QP solver of
               ``--rti-qp-solvers``, replayed at the same states interleaved with the converged one
               (each warm-started from its own last solution): build, median / p99 time, failed QPs,
               its sub-optimality (J_rti - J_converged) / |J_converged| and the largest violation of
               the NLP's constraints at its solution

The instruction counts of ``nominal``, ``rows``, ``control`` and of the hold rows as the step runs
them: ``hold_state`` (once per step), ``hold_input`` (per input) and ``hold_input_jacobian``.

The last line is one JSON object with, per model, ``<model>_build_s`` (derive + generate +
compile), ``<model>_step_c_median_us``, ``<model>_step_c_p99_us``, ``<model>_mpc_median_ms``,
``<model>_mpc_build_s``, ``<model>_mpc_rti_median_ms``, ``<model>_mpc_rti_p99_ms``,
``<model>_mpc_rti_build_s`` and the parts.

    python examples/bench_scaling.py [--models paper_2link panda] [--reps 5] [--mpc-timeout 300] [--no-mpc]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import tempfile
import time

import numpy as np

from cogsym import Params

MODELS = ("paper_2link", "planar_3link", "ur5", "panda")


def _pct(values) -> tuple[float, float]:
    v = np.asarray(values, float)
    return float(np.median(v)), float(np.percentile(v, 99))


class _Crocoddyl:
    """The same reaching task for crocoddyl (the anchor): the arm of the URDF cogsym reads, RK4 stages of
    mpc.dt_s, N stages, the costs of (15) without the cognitive states (w_q ||q - q_d||^2 +
    w_qd ||qd - qd_d||^2 + w_tau ||tau||^2 per stage, the state terms at the end) and none of the
    barriers, which it cannot express. Crocoddyl's costs are 1/2 weight r^2 and a running stage's is
    multiplied by its dt, so the weights are doubled and the running ones divided by mpc.dt_s. FDDP
    without bounds, BoxFDDP with the URDF's effort limits; warm-started from the last solution, shifted by a
    stage when ``shift`` (the samples a stage apart), as the real-time iteration is."""

    def __init__(self, robot, params, N: int, box: bool):
        import crocoddyl
        import pinocchio

        model = pinocchio.buildModelFromXML(robot.urdf_text)
        model.gravity.linear[:] = (0.0, 0.0, -robot.g0)
        mp, self.n, self.N = params.mpc, model.nq, N
        state = crocoddyl.StateMultibody(model)
        actuation = crocoddyl.ActuationModelFull(state)
        weights = np.r_[np.full(self.n, 2 * mp.w_q), np.full(self.n, 2 * mp.w_qd)]

        def stage(terminal: bool):
            per_stage = 1.0 if terminal else 1.0 / mp.dt_s  # undoes the running cost's factor dt
            costs = crocoddyl.CostModelSum(state, actuation.nu)
            track = crocoddyl.CostModelResidual(state, crocoddyl.ActivationModelWeightedQuad(weights),
                                                crocoddyl.ResidualModelState(state, np.zeros(2 * self.n), actuation.nu))
            costs.addCost("state", track, per_stage)
            if not terminal:
                effort = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state, actuation.nu))
                costs.addCost("effort", effort, 2 * mp.w_tau * per_stage)
            dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
            iam = crocoddyl.IntegratedActionModelRK(dam, crocoddyl.RKType.four, 0.0 if terminal else mp.dt_s)
            if box and not terminal:
                iam.u_lb, iam.u_ub = -model.effortLimit.copy(), model.effortLimit.copy()
            return iam

        self.running = [stage(False) for _ in range(N)]
        self.terminal = stage(True)
        self.problem = crocoddyl.ShootingProblem(np.zeros(2 * self.n), self.running, self.terminal)
        self.solver = (crocoddyl.SolverBoxFDDP if box else crocoddyl.SolverFDDP)(self.problem)
        self.xs = self.us = None

    def solve(self, x, ref, shift: bool = True) -> tuple[float, int, bool]:
        """Solve from the arm's state x[:2n] for ref (2n, N+1); (seconds, iterations, converged)."""
        n = self.n
        t0 = time.perf_counter()
        x0 = np.asarray(x[: 2 * n], float)
        self.problem.x0 = x0
        for k, m in enumerate(self.running + [self.terminal]):
            m.differential.costs.costs["state"].cost.residual.reference = ref[:, k]
        if self.xs is None:
            xs, us = [x0] * (self.N + 1), list(self.problem.quasiStatic([x0] * self.N))
        elif shift:
            xs, us = list(self.xs[1:]) + [self.xs[-1]], list(self.us[1:]) + [self.us[-1]]
            xs[0] = x0
        else:
            xs, us = [x0] + list(self.xs[1:]), list(self.us)
        ok = self.solver.solve(xs, us, 50, False)
        self.xs, self.us = list(self.solver.xs), list(self.solver.us)
        return time.perf_counter() - t0, int(self.solver.iter), bool(ok)


def _mpc_child(name: str, build_dir: str, states: int, hessian: str | None, rti_solvers: list[str], queue) -> None:
    """Build the model's MPC (N = 20), converged and by real-time iteration (one per QP solver of
    ``rti_solvers``), and replay them interleaved at the first ``states`` states of a run."""
    from cogsym import horizon_reference, load, model_spec, Mpc, reference_for, RtiMpc, RunSpec, simulate, UrdfArm

    spec = model_spec(name)
    params = spec.params.override(mpc={"horizon": 20} | ({"hessian": hessian} if hessian else {}))
    loaded = load(spec, build_dir=build_dir)
    tr = simulate(loaded, params, RunSpec("disturbance", "proposed"))
    t0 = time.perf_counter()
    mpc = Mpc(loaded.model, params, build_dir=build_dir)
    build_s = time.perf_counter() - t0
    rtis = {}
    for solver in rti_solvers:
        t0 = time.perf_counter()
        rtis[solver] = (RtiMpc(loaded.model, params, qp_solver=solver, build_dir=build_dir), time.perf_counter() - t0)
    anchors = {}
    if isinstance(loaded.model.spec.robot, UrdfArm):
        try:
            anchors = {"crocoddyl_fddp": _Crocoddyl(loaded.model.spec.robot, params, mpc.N, box=False),
                       "crocoddyl_boxfddp": _Crocoddyl(loaded.model.spec.robot, params, mpc.N, box=True)}
        except ImportError as exc:
            print(f"crocoddyl anchors skipped: {exc} (pip install 'cogsym[anchors]')", flush=True)
    anchor_wall = {a: [] for a in anchors}
    anchor_iters = {a: [] for a in anchors}
    anchor_failed = {a: 0 for a in anchors}
    stride = int(round(mpc.tr.dt_s / params.sim.dt_s))  # samples per MPC stage
    ref = reference_for(loaded.with_settings(params), np.arange(len(tr["t"]) + (mpc.N + 1) * stride) * params.sim.dt_s)
    wall, failed = [], 0
    rti_wall = {s: [] for s in rtis}
    rti_failed = {s: 0 for s in rtis}
    gap, violation = {s: [] for s in rtis}, {s: [] for s in rtis}
    for k in range(min(states, len(tr["t"]))):
        inp = tr.step_inputs(k)
        horizon = horizon_reference(ref, k, mpc.N, stride)
        args = (inp.x, inp.alpha, inp.c_task, inp.f_int, horizon)
        sol = mpc.solve(*args, shift=stride == 1)
        wall.append(sol.wall_s * 1e3)
        failed += not sol.ok
        for s, (rti, _) in rtis.items():
            r = rti.solve(*args, shift=stride == 1)  # as the controller does (cogsym.control.mpc.controller)
            rti_wall[s].append(r.wall_s * 1e3)
            rti_failed[s] += not r.ok
            if sol.ok and r.ok:
                j_conv = rti.objective(mpc.warm_start, *args[1:])
                gap[s].append((rti.objective(rti.warm_start, *args[1:]) - j_conv) / max(abs(j_conv), 1e-12))
                violation[s].append(rti.violation(rti.warm_start, *args[1:]))
        for a, anchor in anchors.items():
            seconds, iters, ok = anchor.solve(inp.x, horizon, shift=stride == 1)
            anchor_wall[a].append(seconds * 1e3)
            anchor_iters[a].append(iters)
            anchor_failed[a] += not ok
    med, p99 = _pct(wall)
    st = mpc.problem.stages
    out = {"mpc_hessian": params.mpc.hessian, "mpc_build_s": build_s, "mpc_median_ms": med, "mpc_p99_ms": p99,
           "mpc_failed": failed, "mpc_states": len(wall),
           "mpc_stage_jac_instructions": st.stage_jac.n_instructions(),
           "mpc_stage_vjp_instructions": st.stage_vjp.n_instructions()}
    for i, (s, (rti, rti_build_s)) in enumerate(rtis.items()):
        med, p99 = _pct(rti_wall[s])
        part = {"median_ms": med, "p99_ms": p99, "build_s": rti_build_s, "failed": rti_failed[s],
                "suboptimality_median": float(np.median(gap[s])) if gap[s] else None,
                "suboptimality_p99": float(np.percentile(gap[s], 99)) if gap[s] else None,
                "violation_max": float(np.max(violation[s])) if violation[s] else None}
        out |= {f"mpc_rti_{s}_{k}": v for k, v in part.items()}
        if i == 0:  # the first solver named (the default's) is the RTI's headline
            out |= {"mpc_rti_qp_solver": s} | {f"mpc_rti_{k}": v for k, v in part.items()}
    for a in anchors:
        med, p99 = _pct(anchor_wall[a])
        out |= {f"{a}_median_ms": med, f"{a}_p99_ms": p99, f"{a}_iterations_median": float(np.median(anchor_iters[a])),
                f"{a}_not_converged": anchor_failed[a]}
    if anchors:
        out["crocoddyl_ratio_mpc_over_fddp"] = out["mpc_median_ms"] / out["crocoddyl_fddp_median_ms"]
        out["crocoddyl_ratio_rti_over_fddp"] = out.get("mpc_rti_median_ms", float("nan")) / out["crocoddyl_fddp_median_ms"]
        out["crocoddyl_ratio_rti_over_boxfddp"] = (out.get("mpc_rti_median_ms", float("nan"))
                                                   / out["crocoddyl_boxfddp_median_ms"])
        try:
            import mim_solvers  # noqa: F401
            out["mim_solvers_note"] = "imports; not benchmarked here"
        except Exception as exc:  # an installed wheel that cannot load its libraries raises ImportError or OSError
            out["mim_solvers_note"] = f"unavailable: {type(exc).__name__}: {exc}"
    queue.put(out)


def bench_model(name: str, reps: int, mpc_states: int, mpc_timeout: float, hessian: str | None = None,
                rti_solvers: tuple[str, ...] = (Params().mpc.rti_qp_solver,), mpc: bool = True) -> dict:
    from cogsym import build_model, check_build, ensure_build, FastStep, load, model_spec, RunSpec, simulate

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        spec = model_spec(name)
        t0 = time.perf_counter()
        model = build_model(spec)
        out["derive_s"] = time.perf_counter() - t0
        out |= {f"{f}_instructions": model.function(f).n_instructions()
                for f in ("nominal", "rows", "control", "hold_state", "hold_input", "hold_input_jacobian")}
        t0 = time.perf_counter()
        check_build(model, tmp)  # generates the sources (and finds no build)
        out["generate_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ensure_build(model, tmp)  # generates again, then compiles
        out["compile_s"] = time.perf_counter() - t0 - out["generate_s"]
        out["build_s"] = out["derive_s"] + out["generate_s"] + out["compile_s"]
        loaded = load(spec, build_dir=tmp)
        params = spec.params
        tr = simulate(loaded, params, RunSpec("disturbance", "proposed"))
        states = [tr.step_inputs(k) for k in range(len(tr["t"]))]
        fast = FastStep(loaded, tau_h_max=params.safety.tau_h_max_Nm, dt=params.sim.dt_s)
        ns = []
        for inp in states:
            fast.set(inp)
            ns.append(fast.bench(reps))
        out["step_c_median_us"], out["step_c_p99_us"] = (v / 1e3 for v in _pct(np.concatenate(ns)))
        py = []
        for inp in states:
            t0 = time.perf_counter()
            fast.step(inp)
            py.append(time.perf_counter() - t0)
        out["step_python_median_us"], out["step_python_p99_us"] = (v * 1e6 for v in _pct(py))
        out["n"], out["rows"], out["steps"] = loaded.model.system.n, len(loaded.model.derived), len(states)
        if not mpc:
            return out | {"mpc_median_ms": None, "mpc_note": "not timed (--no-mpc)"}
        queue = mp.get_context("spawn").Queue()
        child = mp.get_context("spawn").Process(target=_mpc_child, args=(name, tmp, mpc_states, hessian, list(rti_solvers), queue))
        child.start()
        child.join(mpc_timeout)
        if child.is_alive():
            child.kill()
            child.join()
            out |= {"mpc_build_s": None, "mpc_median_ms": None, "mpc_p99_ms": None,
                    "mpc_note": f"timeout: no result within {mpc_timeout:g} s"}
        elif not queue.empty():
            out |= queue.get()
        else:
            out |= {"mpc_build_s": None, "mpc_median_ms": None, "mpc_note": f"failed (exit {child.exitcode})"}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", nargs="+", default=list(MODELS))
    ap.add_argument("--reps", type=int, default=5, help="C-timed calls per state")
    ap.add_argument("--mpc-states", type=int, default=300, help="states at which the MPC is replayed")
    ap.add_argument("--mpc-timeout", type=float, default=300.0, help="seconds for the MPC's build and replay")
    ap.add_argument("--rti-qp-solvers", nargs="+", default=[Params().mpc.rti_qp_solver],
                    help="the real-time iteration's QP solvers to time (the first is the headline mpc_rti_*)")
    ap.add_argument("--mpc-hessian", choices=("exact", "gauss-newton"), default=None,
                    help="the MPC oracle's Hessian for every model (mpc.hessian; default: each model's own, "
                         "exact for the planar arms, Gauss-Newton for the URDF arms)")
    ap.add_argument("--no-mpc", action="store_true", help="time the CBF step alone (no MPC, no anchors)")
    args = ap.parse_args(argv)
    res: dict = {}
    for name in args.models:
        r = bench_model(name, args.reps, args.mpc_states, args.mpc_timeout, args.mpc_hessian,
                        tuple(args.rti_qp_solvers), mpc=not args.no_mpc)
        mpc = (f"MPC N=20 ({r['mpc_hessian']} Hessian) build {r['mpc_build_s']:.1f} s, solve median "
               f"{r['mpc_median_ms']:.2f} ms, "
               f"p99 {r['mpc_p99_ms']:.2f} ms (stage Jacobian {r['mpc_stage_jac_instructions']} instructions, "
               f"stage adjoint {r['mpc_stage_vjp_instructions']}); RTI ({r['mpc_rti_qp_solver']}) build "
               f"{r['mpc_rti_build_s']:.1f} s, median {r['mpc_rti_median_ms']:.2f} ms, p99 {r['mpc_rti_p99_ms']:.2f} ms, "
               f"{r['mpc_rti_failed']} failed, sub-optimality median {r['mpc_rti_suboptimality_median']}, "
               f"largest violation {r['mpc_rti_violation_max']}"
               if r.get("mpc_median_ms") is not None else f"MPC {r.get('mpc_note')}")
        print(f"{name:>12} (n = {r['n']}, {r['rows']} rows): derive {r['derive_s']:.2f} s, generate "
              f"{r['generate_s']:.2f} s, compile {r['compile_s']:.2f} s (build {r['build_s']:.1f} s); C step median "
              f"{r['step_c_median_us']:.2f} us, p99 {r['step_c_p99_us']:.2f} us; Python call median "
              f"{r['step_python_median_us']:.1f} us; instructions nominal {r['nominal_instructions']} + rows "
              f"{r['rows_instructions']} as one control {r['control_instructions']}, hold rows "
              f"{r['hold_state_instructions']} + {r['hold_input_instructions']} per input (Jacobian "
              f"{r['hold_input_jacobian_instructions']}); {mpc}", flush=True)
        res |= {f"{name}_{k}": v for k, v in r.items()}
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
