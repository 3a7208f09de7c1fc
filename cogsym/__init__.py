"""cogsym: robust control-barrier-function shared control with operator attention and trust.

The pipeline, one subpackage per stage (a lower stage never imports a higher one)::

    declare    params, robots, system, barriers, spec (ModelSpec), registry
    symbolic   hocbf (the HOCBF rows), laws (authority, regulator), model (the Function table)
    codegen    functions (CasADi C), step (the C step from templates/), mujoco_loop (the C loop
               against MuJoCo), export
    compile    toolchain, builds (hashed, verified), runtime (C or CasADi backend)
    control    base (the Controller interface), cbf_qp (clarabel), fast (the C step), mpc/
    certify    envelope (the human-torque bounds a build is safe for), physical (what no controller
               can do), feasibility (whether any input meets the hard rows)
    sim        scenarios, humans, references, plants, mujoco_plant, loop (ClosedLoop), simulate, compiled_loop,
               mujoco_loop, trajectory
    study      metrics, figures, paper (`cogsym run`), compare
    view       geometry (an arm's links and poses), replay (`cogsym view`: a run in 3-D, one HTML file)

The names a user needs are here, imported on first use (``import cogsym`` itself
imports nothing heavy, builds nothing and reads no environment)::

    import cogsym
    params = cogsym.Params()
    loaded = cogsym.load(cogsym.model_spec("paper_2link", params))
    step = cogsym.FastStep(loaded, params, method="proposed", tau_h_max=1.0)
    tr = cogsym.simulate(loaded, params, cogsym.RunSpec("fault", "proposed"))
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> (the module that defines it, its name there)
_API = {name: (module, attr or name) for name, module, attr in (
    # declare: parameters, robots, barriers, model declarations
    ("Params", "cogsym.declare.params", None),
    ("read_toml", "cogsym.declare.params", None),
    ("Robot", "cogsym.declare.robots", None),
    ("PlanarArm", "cogsym.declare.robots", None),
    ("Barrier", "cogsym.declare.barriers", None),
    ("ClassK", "cogsym.declare.barriers", None),
    ("ControlSphere", "cogsym.declare.barriers", None),
    ("UrdfArm", "cogsym.declare.urdf", None),
    ("example_robot_urdf", "cogsym.declare.urdf", None),
    ("ModelSpec", "cogsym.declare.spec", None),
    ("arm_spec", "cogsym.declare.spec", None),
    ("MODELS", "cogsym.declare.registry", None),
    ("ARMS", "cogsym.declare.registry", None),
    ("model_spec", "cogsym.declare.registry", None),
    ("paper_2link", "cogsym.declare.registry", None),
    ("redeclared_arm", "cogsym.declare.registry", None),
    ("urdf_spec", "cogsym.declare.registry", None),
    ("urdf_model_name", "cogsym.declare.registry", None),
    ("describe_model", "cogsym.declare.registry", None),
    ("derive_arm", "cogsym.declare.derive", None),
    ("check_urdf", "cogsym.declare.urdf_tree", None),
    # differentiate, generate, compile, load
    ("build_model", "cogsym.symbolic.model", None),
    ("Toolchain", "cogsym.compile.toolchain", None),
    ("export", "cogsym.buildtool", None),
    ("check_build", "cogsym.compile.builds", None),
    ("ensure_build", "cogsym.compile.builds", None),
    ("default_build_dir", "cogsym.compile.builds", None),
    ("load", "cogsym.compile.runtime", None),
    # control
    ("Controller", "cogsym.control.base", None),
    ("StepInputs", "cogsym.control.base", None),
    ("StepResult", "cogsym.control.base", None),
    ("Status", "cogsym.status", None),
    ("METHODS", "cogsym.control.cbf_qp", None),
    ("CbfQpController", "cogsym.control.cbf_qp", None),
    ("FastStep", "cogsym.control.fast", None),
    ("robust_feasibility", "cogsym.certify.feasibility", None),
    ("compute_envelope", "cogsym.certify.envelope", None),
    ("envelope_for", "cogsym.certify.envelope", None),
    ("inside_envelope", "cogsym.certify.envelope", None),
    ("Mpc", "cogsym.control.mpc.solver", None),
    ("RtiMpc", "cogsym.control.mpc.rti", None),
    ("MpcController", "cogsym.control.mpc.controller", None),
    ("horizon_reference", "cogsym.control.mpc.controller", None),
    # simulate
    ("HUMANS", "cogsym.sim.humans", None),
    ("circle_reference", "cogsym.sim.references", None),
    ("reference_for", "cogsym.sim.references", None),
    ("Scenario", "cogsym.sim.scenarios", None),
    ("initial_state", "cogsym.sim.simulate", None),
    ("RunSpec", "cogsym.sim.simulate", None),
    ("ClosedLoop", "cogsym.sim.loop", None),
    ("Signals", "cogsym.sim.loop", None),
    ("LoopLog", "cogsym.sim.loop", None),
    ("simulate", "cogsym.sim.simulate", None),
    ("read_trajectory", "cogsym.sim.trajectory", "read"),
    ("save_mujoco_plant", "cogsym.sim.mujoco_plant", None),
    # measure
    ("run_metrics", "cogsym.study.metrics", None),
    ("hard_barrier_minima", "cogsym.study.metrics", None),
    ("hard_barrier_line", "cogsym.study.metrics", None),
    ("true_runs", "cogsym.study.metrics", None),
    ("run_figures", "cogsym.study.figures", None),
    ("arm_figure", "cogsym.study.figures", None),
    ("infeasible_mask", "cogsym.study.worst_case", None),
    ("violation_episodes", "cogsym.study.worst_case", None),
    ("mass_corners", "cogsym.declare.params", None),
    ("safety_matrix", "cogsym.study.worst_case", None),
    ("summarise_safety", "cogsym.study.worst_case", "summarise"),
    ("run_study", "cogsym.study.paper", None),
    # view
    ("write_replay", "cogsym.view.replay", None),
    # campaigns (the [campaign] extra)
    ("campaign_from_dict", "cogsym.campaign.spec", None),
    ("load_campaign", "cogsym.campaign.spec", None),
    ("run_campaign", "cogsym.campaign.engine", None),
    ("campaign_model", "cogsym.campaign.runner", "model_for"),
    ("simulate_campaign_row", "cogsym.campaign.runner", "simulate_row"),
    ("read_campaign_row", "cogsym.campaign.store", "read_row"),
    ("verify_campaign", "cogsym.campaign.store", "verify_store"),
    ("forget_campaign_models", "cogsym.campaign.runner", "forget_models"),
)}
__all__ = sorted(_API)


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'cogsym' has no attribute {name!r}; the public names are {', '.join(__all__)}")
    module, attr = _API[name]
    if module.startswith("cogsym.campaign."):
        from cogsym.errors import require_extra

        require_extra("campaign", f"cogsym.{name}")
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
