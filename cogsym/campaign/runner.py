"""Running a campaign's runs: one batch at a time, in whichever process holds it.

:func:`run_batch` is the whole of a worker's job, the same function in the
single-process loop and in a Dask worker: for each run spec (a row of
:meth:`~cogsym.campaign.spec.Campaign.runs`) it loads the model for the run's
parameters (each distinct build once per process: content-hash builds under a lock,
so concurrent workers compile a build once and reuse it), simulates the run
(:func:`cogsym.sim.simulate.simulate`, ``loop="auto"``: the compiled loop where the
method has one, the Python loop otherwise) and returns the spec with its outcomes
(:func:`outcomes`) and its own time ``wall_s`` (the simulation: its build's load is not a
run's). A run that raises is returned with ``error`` set and its outcomes empty; it never
takes the batch down. Only an interrupt escapes.
"""

from __future__ import annotations

import json
import time
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np

from cogsym.compile.runtime import LoadedModel, load
from cogsym.declare.params import Params
from cogsym.declare.registry import model_spec
from cogsym.declare.spec import ModelSpec
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.sim.trajectory import Trajectory
from cogsym.study.metrics import run_metrics
from cogsym.study.worst_case import infeasible_steps, max_human_torque, violating_while_feasible

#: outcome columns of every run, in order (then min_h_<barrier>, max_slack_<barrier>)
OUTCOMES = ("violating_samples", "violating_substeps", "violating_while_feasible", "infeasible_steps", "margin_unmet",
            "fallbacks", "J_e", "J_u", "mean_delta_obs", "max_delta_obs", "max_tau_h", "inside_envelope",
            "envelope_tau_h_max", "loop", "wall_s", "build", "error")
INT_OUTCOMES = ("violating_samples", "violating_substeps", "violating_while_feasible", "infeasible_steps", "margin_unmet",
                "fallbacks")
BOOL_OUTCOMES = ("inside_envelope",)
STR_OUTCOMES = ("loop", "build", "error")

#: models loaded in this process, by build (model name and compiled parameters), the most
#: recently used last; runs whose parameters differ only in what is read at run time share one
_LOADED: OrderedDict[tuple, LoadedModel] = OrderedDict()
#: at most this many stay loaded (a sweep of compiled parameters loads one per point)
MAX_LOADED = 8


#: the declaration of each (model, overrides) met in this process: declaring one checks every
#: barrier and class-K function, which costs more than a short run
_SPECS: dict[tuple[str, str], ModelSpec] = {}


def forget_models() -> None:
    """Drop the models this process loaded for campaign rows (:func:`model_for` loads them again)."""
    _LOADED.clear()


def model_for(model: str, overrides: Mapping[str, Any], build_dir: str | None, backend: str) -> LoadedModel:
    """The loaded model for ``overrides``, run with their settings (each build loaded once per process)."""
    text = json.dumps(overrides, sort_keys=True)
    if (model, text) not in _SPECS:
        _SPECS[(model, text)] = model_spec(model, Params.from_dict(overrides))
    spec = _SPECS[(model, text)]
    key = (model, json.dumps(spec.params.compiled_part(), sort_keys=True), str(build_dir), backend)
    if key in _LOADED:
        _LOADED.move_to_end(key)
    else:
        _LOADED[key] = load(spec, backend=backend, build_dir=build_dir)
        while len(_LOADED) > MAX_LOADED:
            _LOADED.popitem(last=False)
    return _LOADED[key].with_settings(spec.params.settings)


def run_spec(spec: Mapping[str, Any]) -> RunSpec:
    """The :class:`RunSpec` of a campaign row."""
    scale = spec.get("mass_scale")
    return RunSpec(spec["scenario"], spec["method"], float(spec["tau_h_max"]), int(spec["seed"]), human=spec["human"],
                   mass_scale=None if scale is None else tuple(float(v) for v in scale),
                   plant=spec.get("plant") or "model")


def envelope_of(loaded: LoadedModel):
    """The envelope of a run's build (computed once per build, sample time and search, and kept beside
    the builds: :func:`cogsym.certify.envelope.envelope_for`); None where none can be searched
    (:func:`cogsym.certify.envelope.why_no_envelope`: the CasADi backend, no hard speed barrier)."""
    from cogsym.certify.envelope import envelope_for, why_no_envelope

    return envelope_for(loaded)[0] if why_no_envelope(loaded) is None else None


def envelope_checks(specs: list[dict[str, Any]], build_dir: str | None = None, backend: str = "c") -> list[dict]:
    """Before they run: whether each run of ``specs`` (a group of one model and one parameter point,
    as :func:`cogsym.campaign.engine.by_point` makes) lies inside its build's envelope, as
    ``{"run", "inside", "why"}`` with the reason of :func:`cogsym.sim.simulate.envelope_meta`.
    ``inside`` is None where no envelope is searched or the model does not load (its runs then record
    the error). The model is loaded and its envelope searched (or read from beside the build) in this
    process, so that the runs find both ready."""
    from cogsym.certify.envelope import envelope_for, why_no_envelope
    from cogsym.sim.simulate import envelope_meta

    try:
        loaded = model_for(specs[0]["model"], json.loads(specs[0]["params"]), build_dir, backend)
        if (reason := why_no_envelope(loaded)) is not None:
            return [{"run": s["run"], "inside": None, "why": f"no envelope ({reason})"} for s in specs]
        envelope = envelope_for(loaded)[0]
        checks = []
        for s in specs:
            meta = envelope_meta(envelope, loaded.params, run_spec(s), build=loaded.build.source.tag)
            checks.append({"run": s["run"], "inside": meta["inside_envelope"], "why": meta["envelope_reason"]})
        return checks
    except Exception as exc:  # the runs record it, each as its error row
        return [{"run": s["run"], "inside": None,
                 "why": f"the model or its envelope failed ({type(exc).__name__}: {exc})"} for s in specs]


def simulate_row(spec: Mapping[str, Any], build_dir: str | None = None, backend: str = "c") -> Trajectory:
    """Simulate the run a campaign row describes (what ``cogsym simulate --from-row`` does)."""
    loaded = model_for(spec["model"], json.loads(spec["params"]), build_dir, backend)
    return simulate(loaded, None, run_spec(spec), loop="auto", envelope=envelope_of(loaded))


def outcomes(tr: Trajectory) -> dict[str, Any]:
    """A run's outcome columns (all but ``wall_s`` and ``error``).

    ``violating_samples`` / ``violating_substeps``: samples / holds with a hard barrier
    below 0 (a hold: the sample and the plant's sub-steps after it); ``min_h_<b>``: the
    barrier's minimum over every sample and sub-step; ``infeasible_steps``: steps whose hard
    rows admitted no input together, so that the step relaxed them or braked
    (:func:`~cogsym.study.worst_case.infeasible_mask`: there the rows cannot all hold, Theorem 1's
    premise fails);
    ``violating_while_feasible``: the violating holds with no infeasible step in their episode
    or just before it (:func:`~cogsym.study.worst_case.violating_while_feasible`);
    ``inside_envelope``: whether the run lay inside its build's envelope (``cogsym envelope``), whose
    bound is ``envelope_tau_h_max`` (null for the CasADi backend)."""
    m = run_metrics(tr)
    out = {
        "violating_samples": m["hard_violations"],
        "violating_substeps": m["hard_violations_substep"],
        "violating_while_feasible": violating_while_feasible(tr),
        "infeasible_steps": infeasible_steps(tr),
        "margin_unmet": m["margin_unmet"],
        "fallbacks": m["fallback_steps"],
        "J_e": m["J_e"],
        "J_u": m["J_u"],
        "mean_delta_obs": m["mean_delta_obs"],
        "max_delta_obs": m["max_delta_obs"],
        "max_tau_h": max_human_torque(tr),
        "inside_envelope": tr.meta.get("inside_envelope"),
        "envelope_tau_h_max": tr.meta.get("envelope_tau_h_max_Nm", float("nan")),
        "loop": tr.meta["loop"],
        "build": tr.meta["build"] or "",
    }
    for j, name in enumerate(tr.meta["barriers"]):
        out[f"min_h_{name}"] = float(np.min(tr["h_substep_min"][:, j]))
        out[f"max_slack_{name}"] = m[f"max_slack_{name}"]
    return out


def run_batch(specs: list[dict[str, Any]], build_dir: str | None = None, backend: str = "c") -> list[dict[str, Any]]:
    """Every run of ``specs`` with its outcomes (see the module docstring)."""
    rows = []
    for spec in specs:
        t0 = time.perf_counter()
        loaded = None
        try:
            loaded = model_for(spec["model"], json.loads(spec["params"]), build_dir, backend)
            envelope = envelope_of(loaded)
            t0 = time.perf_counter()  # the run's own time: its build's load (once per process) is not a run's
            tr = simulate(loaded, None, run_spec(spec), loop="auto", envelope=envelope)
            row = dict(spec) | outcomes(tr) | {"error": ""}
        except Exception as exc:  # recorded, not raised: one bad run must not lose the batch
            build = loaded.build.source.tag if loaded is not None and loaded.build is not None else ""
            row = dict(spec) | {"error": f"{type(exc).__name__}: {exc}", "build": build}
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


def rerun_label(spec: Mapping[str, Any]) -> str:
    """The trajectory file name ``cogsym simulate --from-row`` gives a row's re-run."""
    return f"run{spec['run']}_{run_spec(spec).label()}"
