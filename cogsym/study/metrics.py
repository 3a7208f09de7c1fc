"""Performance metrics of Section 3.4, per run and normalised over compared methods.

Per run (N samples, dt, horizon T = N dt)::

    J_e  = sqrt(1/N sum_k ||q_k - q_d,k||^2)
    hard_violations     samples with any hard barrier < 0 (obstacles, joint limits, speed);
                        ``_substep``: holds whose minimum over the sample and its sub-steps is < 0
    obstacle_violations samples with h_obs < 0, the obstacle only (the paper's "violations",
                        Table 2); ``_substep`` likewise over the holds (h_obs_substep_min)
    J_s  = 1/N sum_k max(0, -h_obs,k)          (0 for a model without obstacles, whose
                                               h_obs is NaN; min_h_obs stays NaN)
    J_u  = sum_k ||tau_r,k||^2 dt              (the robot torque; ASSUMPTION, docs/assumptions.md)
    AAE  = 1/T sum_k |alpha_dot_k| dt          (alpha_dot from (31); 0 for fixed weight)
    CCI  = 1/N sum_k |alpha_k - alpha*_k|,     alpha* = alpha_d(A, T, P) of (29) (ASSUMPTION)

Across the compared set M of methods::

    J~_i = J_i / max_M J_i  (0 when the max is 0)       CSPI = 0.3 J~_e + 0.5 J~_s + 0.2 J~_u
    AAE~ = AAE / max_M AAE   CCI~ = 1 - CCI / max_M CCI  HRAI = 0.5 AAE~ + 0.5 CCI~
    CSPI_final = CSPI + (1 - HRAI)
"""

from __future__ import annotations

import numpy as np

from cogsym.sim.trajectory import Trajectory
from cogsym.status import Status

W_CSPI = (0.3, 0.5, 0.2)
W_HRAI = (0.5, 0.5)


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) of every run of consecutive True entries of ``mask``: mask[start:end] is True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(mask, bool).astype(np.int8), [0]])))
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2])]


#: the barrier kinds in the order grouped figures and lines show them, and their words
KIND_LABELS = {"obstacle": "obstacles", "joint_limit": "joint limits", "velocity": "speed", "attention": "attention"}


def barrier_groups(tr: Trajectory) -> list[tuple[str, np.ndarray]]:
    """The run's barriers grouped by kind (``meta["barrier_kinds"]``): (words, indices into
    ``meta["barriers"]``) for the obstacles, joint limits, speed and attention, then any other kind."""
    names = tr.meta["barriers"]
    kinds = np.array(tr.meta.get("barrier_kinds") or ["state"] * len(names))
    order = list(KIND_LABELS) + sorted(set(kinds.tolist()) - set(KIND_LABELS))
    return [(KIND_LABELS.get(k, k), np.flatnonzero(kinds == k)) for k in order if np.any(kinds == k)]


def _hard_holds(tr: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """The hard barriers' names and their minimum over each hold (the sample and its sub-steps)."""
    hard = tr.hard
    return np.array(tr.meta["barriers"])[hard], np.minimum(tr["h"][:, hard], tr["h_substep_min"][:, hard])


def hard_barrier_minima(tr: Trajectory) -> dict[str, float]:
    """Each hard barrier's minimum over the run, at the samples and over every hold's sub-steps."""
    names, H = _hard_holds(tr)
    return {str(name): float(np.min(H[:, k])) for k, name in enumerate(names)}


def hard_barrier_line(tr: Trajectory) -> str:
    """The run's verdict line: which hard barriers went below zero (at a sample or between samples),
    how far and in how many holds, whatever the QP's slack, fallback or margin counters say, and
    whichever barrier it is; or that none did."""
    names, H = _hard_holds(tr)
    low = [(float(np.min(H[:, k])), str(name), int(np.sum(~(H[:, k] >= 0)))) for k, name in enumerate(names)
           if not np.min(H[:, k]) >= 0]
    if not low:
        return f"verdict: every hard barrier held ({len(names)} of them, at the samples and between them)"
    worst = ", ".join(f"{name} (min {m:.3g}, below zero in {n} of {len(H)} holds)" for m, name, n in sorted(low))
    held = [str(n) for n in names if n not in {name for _, name, _ in low}]
    return (f"verdict: HARD BARRIER VIOLATED: {len(low)} of {len(names)} went below zero: {worst}"
            + (f"; held: {', '.join(held)}" if held else ""))


def fallback_causes(tr: Trajectory) -> dict[str, int]:
    """The fallback steps by cause: ``fallbacks_over_budget`` (an MPC solve longer than
    mpc.time_budget_s: the machine's speed) and ``fallbacks_failed`` (a solve that failed: the MPC's
    NLP, or the QP's iterations or its own check)."""
    fb = np.asarray(tr["fallback"], bool)
    codes = tr["status"].astype(np.int64) if "status" in tr.arrays else np.zeros(len(fb), np.int64)
    failed = Status.MPC_FAILED | Status.QP_NOT_CONVERGED | Status.KKT_CHECK_FAILED
    return {"fallbacks_over_budget": int(np.sum(fb & ((codes & Status.OVER_BUDGET) != 0))),
            "fallbacks_failed": int(np.sum(fb & ((codes & failed) != 0)))}


def safety_verdict(m: dict) -> str:
    """A run's safety in a word, from :func:`run_metrics`: ``"held"`` (every hard barrier >= 0 at the
    samples and sub-steps, every step the controller's own), ``"held with k fallbacks"`` (safe, but
    k steps were another controller's, so the safety is not this one's alone) or ``"violated"``."""
    if m["hard_violations"] or m["hard_violations_substep"]:
        return "violated"
    return "held" if not m["fallback_steps"] else f"held with {m['fallback_steps']} fallbacks"


def run_metrics(tr: Trajectory) -> dict[str, float]:
    """Raw metrics and safety counts of one run."""
    dt = tr.dt
    N = len(tr["t"])
    e = tr["q"] - tr["q_d"]
    h_obs = tr["h_obs"]
    names = tr.meta["barriers"]
    out = {
        "J_e": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
        "J_s": float(np.mean(np.maximum(0.0, -h_obs))) if np.any(np.isfinite(h_obs)) else 0.0,
        # ASSUMPTION: J_u integrates the robot's torque tau_r (Section 3.4 does not say which torque),
        # and CCI compares alpha with the desired authority alpha_d of (29) at the same sample (the
        # paper's alpha*, which it does not define further)
        "J_u": float(np.sum(np.sum(tr["tau_r"] ** 2, axis=1)) * dt),
        "AAE": float(np.sum(np.abs(tr["alpha_dot"])) * dt / (N * dt)),
        "CCI": float(np.mean(np.abs(tr["alpha"] - tr["alpha_d"]))),
        "obstacle_violations": int(np.sum(h_obs < 0)),
        "min_h_obs": float(np.min(h_obs)),
        # the velocity barrier h_v = v_max^2 - ||qd||^2 (NaN for a model without one)
        "min_h_v": float(np.min(tr["h_v"])),
        "mean_delta_obs": float(np.mean(tr["delta_obs"])),
        "max_delta_obs": float(np.max(tr["delta_obs"])),
        "fallback_steps": int(np.sum(tr["fallback"])),
        **fallback_causes(tr),
        # MPC steps whose warm-started solve failed and was solved again from the cold start
        "cold_restarts": int(np.sum((tr["status"] & Status.COLD_RESTART) != 0)) if "status" in tr.arrays else 0,
    }
    hard = np.array(tr.meta.get("hard", [True] * len(names)), bool)
    H, Hs = tr["h"][:, hard], tr["h_substep_min"][:, hard]
    out |= {
        "obstacle_violations_substep": int(np.sum(tr["h_obs_substep_min"] < 0)),
        "min_h_obs_substep": float(np.min(tr["h_obs_substep_min"])),
        "min_h_v_substep": float(np.min(tr["h_v_substep_min"])) if "h_v_substep_min" in tr.arrays else float("nan"),
        "hard_violations": int(np.sum(np.any(H < 0, axis=1))),
        "hard_violations_substep": int(np.sum(np.any(Hs < 0, axis=1))),
        "margin_unmet": int(np.sum((tr["status"] & Status.MARGIN_UNMET) != 0)) if "status" in tr.arrays else 0,
    }
    for j, name in enumerate(names):
        out[f"max_slack_{name}"] = float(np.max(tr["slack"][:, j]))
        for kind in ("sd", "unc"):
            key = f"margin_{kind}"
            out[f"mean_{key}_{name}"] = float(np.mean(tr[key][:, j])) if key in tr.arrays else 0.0
    return out


def _normalise(values: list[float]) -> list[float]:
    top = max(values)
    return [v / top if top > 0 else 0.0 for v in values]


def compare(raw: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """Add CSPI, HRAI and CSPI_final to each method's raw metrics (``raw``: method -> metrics)."""
    methods = list(raw)
    norm = {k: _normalise([raw[m][k] for m in methods]) for k in ("J_e", "J_s", "J_u", "AAE", "CCI")}
    out = {}
    for i, m in enumerate(methods):
        cspi = W_CSPI[0] * norm["J_e"][i] + W_CSPI[1] * norm["J_s"][i] + W_CSPI[2] * norm["J_u"][i]
        hrai = W_HRAI[0] * norm["AAE"][i] + W_HRAI[1] * (1.0 - norm["CCI"][i])
        out[m] = raw[m] | {
            "J_e_n": norm["J_e"][i], "J_s_n": norm["J_s"][i], "J_u_n": norm["J_u"][i],
            "AAE_n": norm["AAE"][i], "CCI_n": 1.0 - norm["CCI"][i],
            "CSPI": cspi, "HRAI": hrai, "CSPI_final": cspi + (1.0 - hrai),
        }
    return out
