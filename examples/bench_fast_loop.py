"""Benchmark of the compiled fast loop of the paper's 2-link model, all in one run.

(a) ``paper_2link_step`` called from C in a tight loop, each call timed inside C
    with clock_gettime, with the default margins (the hold rows on) and, on
    the same states, with the paper's rows alone (``safety.sampled_data_margin = false``)
    and with the mass-uncertainty margin too (``uncertainty.masses_rel = 0.3``);
(b) the same step called from Python through cffi (bound buffers, inputs already
    in place), timed in batches;
(c) the reference path: CbfQpController.step (compiled rows and nominal law
    through cffi, the QP with clarabel from Python), timed per call;
(d) the Python user's call ``u = fast.u(x, alpha, c_task, f_int, disturbed, q_d,
    qd_d, qdd_d)`` (inputs copied in, u returned), timed in batches;
(e) the batched call ``fast.batch(...)``: every state in one C call, per state;
and the wall time of one 30 s scenario (3000 steps) in the compiled loop and in
the Python loop. Beside the times it prints how far (d)'s u is from (c)'s on each state
(relative to max(1, |u|)): its largest value and the states beyond 1e-6. The states are those of the proposed method's disturbance run,
so the obstacle row is active where the scenario makes it so. The last line is
one JSON object.

    python examples/bench_fast_loop.py [--reps 20] [--scenario-runs 20]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from cogsym import CbfQpController, FastStep, load, paper_2link, Params, RunSpec, simulate


def _pct(us) -> tuple[float, float]:
    us = np.asarray(us)
    return float(np.median(us)), float(np.percentile(us, 99))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=20, help="C-timed calls per state")
    ap.add_argument("--scenario-runs", type=int, default=20, help="repeats of the compiled 30 s scenario")
    ap.add_argument("--python-runs", type=int, default=3, help="repeats of the Python-loop scenario")
    ap.add_argument("--T", type=float, default=30.0, help="scenario horizon [s]")
    ap.add_argument("--stride", type=int, default=1, help="use every k-th state of the scenario")
    args = ap.parse_args(argv)
    params = Params().override(sim={"T_total_s": args.T})
    run = RunSpec("disturbance", "proposed", 1.0, 0)
    with tempfile.TemporaryDirectory() as tmp:
        loaded = load(paper_2link(params), build_dir=tmp)
        tr = simulate(loaded, params, run, loop="python")
        cases = [tr.step_inputs(k) for k in range(0, len(tr["t"]), args.stride)]
        fast = FastStep(loaded, tau_h_max=1.0, dt=params.sim.dt_s)
        ctrl = CbfQpController(loaded, params, tau_h_max=1.0)
        others = {
            "off": params.override(safety={"sampled_data_margin": False}),
            "unc": params.override(uncertainty={"masses_rel": 0.3}),
        }
        other_fast = {k: FastStep(load(paper_2link(p), build_dir=tmp), tau_h_max=1.0, dt=p.sim.dt_s)
                      for k, p in others.items()}
        other_us = {k: [] for k in others}
        c_us, py_us, cl_us, call_us, agree = [], [], [], [], []
        batch = 50
        u = fast.u
        for case in cases:
            fast.set(case)
            c_us.append(fast.bench(args.reps) / 1e3)
            for k, f in other_fast.items():  # interleaved with (a), so that drift hits all alike
                f.set(case)
                other_us[k].append(f.bench(args.reps) / 1e3)
            t0 = time.perf_counter_ns()
            for _ in range(batch):
                fast()
            py_us.append((time.perf_counter_ns() - t0) / batch / 1e3)
            x, alpha, c, f, d, q_d, qd_d, qdd_d = (case.x, case.alpha, case.c_task, case.f_int, case.disturbed,
                                                   case.q_d, case.qd_d, case.qdd_d)
            t0 = time.perf_counter_ns()
            for _ in range(batch):
                u_c = u(x, alpha, c, f, d, q_d, qd_d, qdd_d)
            call_us.append((time.perf_counter_ns() - t0) / batch / 1e3)
            t0 = time.perf_counter_ns()
            rep = ctrl.step(case)
            cl_us.append((time.perf_counter_ns() - t0) / 1e3)
            agree.append(float(np.max(np.abs(u_c - rep.u)) / max(1.0, float(np.max(np.abs(rep.u))))))
        c_us = np.concatenate(c_us)
        other_us = {k: np.concatenate(v) for k, v in other_us.items()}
        cols = [np.array([getattr(c, k) for c in cases]) for k in
                ("x", "alpha", "c_task", "f_int", "disturbed", "q_d", "qd_d", "qdd_d")]
        batch_us = []
        for _ in range(max(3, args.reps // 4)):
            t0 = time.perf_counter_ns()
            fast.batch(*cols)
            batch_us.append((time.perf_counter_ns() - t0) / len(cases) / 1e3)
        walls_c = [simulate(loaded, params, run, loop="compiled").meta["loop_wall_s"] for _ in range(args.scenario_runs)]
        walls_py = [simulate(loaded, params, run, loop="python").meta["loop_wall_s"] for _ in range(args.python_runs)]
    (a_med, a_p99), (b_med, b_p99), (c_med, c_p99) = _pct(c_us), _pct(py_us), _pct(cl_us)
    (d_med, d_p99), e_med = _pct(call_us), float(np.median(batch_us))
    res = {
        "step_c_median_us": a_med, "step_c_p99_us": a_p99,
        "step_c_margins_off_median_us": _pct(other_us["off"])[0], "step_c_margins_off_p99_us": _pct(other_us["off"])[1],
        "step_c_uncertainty_median_us": _pct(other_us["unc"])[0], "step_c_uncertainty_p99_us": _pct(other_us["unc"])[1],
        "step_py_median_us": b_med, "step_py_p99_us": b_p99,
        "step_py_call_median_us": d_med, "step_py_call_p99_us": d_p99, "step_batch_per_state_us": e_med,
        "step_clarabel_median_us": c_med, "step_clarabel_p99_us": c_p99,
        "scenario_compiled_ms": float(np.median(walls_c)) * 1e3,
        "scenario_python_ms": float(np.median(walls_py)) * 1e3,
        "states": len(cases), "steps_per_scenario": len(tr["t"]),
        # what the timed C step computes, against the Python controller (clarabel) on the same states
        # (np.max: a state where either u is not finite makes it nan, where max() would skip it)
        "agree_max_rel": float(np.max(agree)), "agree_states_over_1e-6": int(np.sum(~(np.array(agree) <= 1e-6))),
    }
    print(f"paper_2link control step over {len(cases)} states of the disturbance scenario (proposed)")
    print(f"  (a) C tight loop        median {a_med:7.3f} us   p99 {a_p99:7.3f} us   (hold rows on, the default)")
    print(f"      paper's rows alone  median {res['step_c_margins_off_median_us']:7.3f} us   "
          f"p99 {res['step_c_margins_off_p99_us']:7.3f} us")
    print(f"      + masses_rel = 0.3  median {res['step_c_uncertainty_median_us']:7.3f} us   "
          f"p99 {res['step_c_uncertainty_p99_us']:7.3f} us")
    print(f"  (b) Python -> cffi      median {b_med:7.3f} us   p99 {b_p99:7.3f} us")
    print(f"  (c) Python + clarabel   median {c_med:7.1f} us   p99 {c_p99:7.1f} us")
    print(f"  (d) fast.u(x, ...)      median {d_med:7.3f} us   p99 {d_p99:7.3f} us")
    print(f"  (e) fast.batch, /state  median {e_med:7.3f} us   ({len(cases)} states per call)")
    print(f"  {res['steps_per_scenario']}-step scenario: compiled loop {res['scenario_compiled_ms']:.2f} ms, "
          f"Python loop {res['scenario_python_ms']:.0f} ms (medians)")
    print(f"  C step vs clarabel: max |du| / max(1, |u|) = {res['agree_max_rel']:.2e}, "
          f"{res['agree_states_over_1e-6']} of {len(cases)} states beyond 1e-6")
    print(json.dumps(res, sort_keys=True))
    return res


if __name__ == "__main__":
    main()
