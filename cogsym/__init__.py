"""cogsym: robust control-barrier-function shared control with operator attention and trust.

The pipeline, one subpackage per stage (a lower stage never imports a higher one)::

    declare    params (Params, Settings), robots, system, barriers, spec (ModelSpec), registry,
               urdf_tree (a URDF read once), urdf (UrdfArm), derive (an arm's choices from its URDF)
    symbolic   hocbf (the HOCBF rows), laws (authority, regulator), model (the Function table)
    codegen    functions (CasADi C), step (the C step from templates/), mujoco_loop (the C loop
               against MuJoCo), export
    compile    toolchain, builds (hashed, verified), runtime (LoadedModel: C or CasADi backend)
    control    base (the Controller interface), cbf_qp (clarabel), fast (the C step), mpc/
    certify    envelope (the human-torque bounds a build is safe for), physical (what no controller
               can do), feasibility (whether any input meets the hard rows)
    sim        scenarios, humans, references, plants, mujoco_plant, loop (ClosedLoop), simulate, compiled_loop,
               mujoco_loop, trajectory
    study      metrics, figures, paper (`cogsym run`), compare
    view       geometry (an arm's links and poses), replay (`cogsym view`: a run in 3-D, one HTML file)
    campaign   spec, engine, runner, store, report (`cogsym campaign`, the [campaign] extra)

``cogsym.__all__`` is the public API: the pipeline's entry points, their types and every
exception, imported on first use (``import cogsym`` itself imports nothing heavy, builds nothing
and reads no environment)::

    import cogsym
    loaded = cogsym.load(cogsym.model_spec("paper_2link"))          # declare, build, load
    step = cogsym.FastStep(loaded, method="proposed", tau_h_max=1.0)  # control: the C step
    tr = cogsym.simulate(loaded, None, cogsym.RunSpec("fault", "proposed"))
    env, _ = cogsym.envelope_for(loaded)                              # certify

A loaded model owns its parameters (``loaded.params``); what a run may choose without a rebuild
is a :class:`Settings` (``loaded.with_settings(...)``, or the ``settings`` argument of every
controller, ``simulate`` and the envelope). The helpers a script may want beside the API (figures,
references, the MPC solvers, campaign rows, ...) live in their modules; ``cogsym.<name>`` still
reaches each of them (``_HELPERS``), and the API page lists them apart.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: the public API: name -> (the module that defines it, its name there)
_API = {name: (module, attr or name) for name, module, attr in (
    # declare: parameters, robots, barriers, a model's declaration
    ("Params", "cogsym.declare.params", None),
    ("Settings", "cogsym.declare.params", None),
    ("Robot", "cogsym.declare.robots", None),
    ("UrdfArm", "cogsym.declare.urdf", None),
    ("Barrier", "cogsym.declare.barriers", None),
    ("ClassK", "cogsym.declare.barriers", None),
    ("ControlSphere", "cogsym.declare.barriers", None),
    ("ModelSpec", "cogsym.declare.spec", None),
    ("model_spec", "cogsym.declare.registry", None),
    ("arm_spec", "cogsym.declare.spec", None),
    # differentiate, generate, compile, load
    ("load", "cogsym.compile.runtime", None),
    ("LoadedModel", "cogsym.compile.runtime", None),
    # control
    ("Controller", "cogsym.control.base", None),
    ("StepInputs", "cogsym.control.base", None),
    ("StepResult", "cogsym.control.base", None),
    ("Status", "cogsym.status", None),
    ("CbfQpController", "cogsym.control.cbf_qp", None),
    ("FastStep", "cogsym.control.fast", None),
    ("MpcController", "cogsym.control.mpc.controller", None),
    # simulate
    ("RunSpec", "cogsym.sim.simulate", None),
    ("simulate", "cogsym.sim.simulate", None),
    ("Trajectory", "cogsym.sim.trajectory", None),
    # certify
    ("Envelope", "cogsym.certify.envelope", None),
    ("envelope_for", "cogsym.certify.envelope", None),
    # measure, view, campaigns
    ("run_metrics", "cogsym.study.metrics", None),
    ("run_study", "cogsym.study.paper", None),
    ("write_replay", "cogsym.view.replay", None),
    ("run_campaign", "cogsym.campaign.engine", None),
    # every exception
    ("CogsymError", "cogsym.errors", None),
    ("ParameterError", "cogsym.errors", None),
    ("ModelError", "cogsym.errors", None),
    ("BarrierError", "cogsym.errors", None),
    ("BuildError", "cogsym.errors", None),
    ("CompilerNotFoundError", "cogsym.errors", None),
    ("ControlError", "cogsym.errors", None),
    ("ControlInputError", "cogsym.errors", None),
    ("UnguardedInputError", "cogsym.errors", None),
    ("DiskFullError", "cogsym.errors", None),
    ("StoreError", "cogsym.errors", None),
    ("MissingExtraError", "cogsym.errors", None),
)}

#: helpers beside the API, each documented in its module (the API page lists them apart)
_HELPERS = {name: (module, attr or name) for name, module, attr in (
    ("read_toml", "cogsym.declare.params", None),
    ("mass_corners", "cogsym.declare.params", None),
    ("PlanarArm", "cogsym.declare.robots", None),
    ("example_robot_urdf", "cogsym.declare.urdf", None),
    ("MODELS", "cogsym.declare.registry", None),
    ("ARMS", "cogsym.declare.registry", None),
    ("paper_2link", "cogsym.declare.registry", None),
    ("redeclared_arm", "cogsym.declare.registry", None),
    ("urdf_spec", "cogsym.declare.registry", None),
    ("urdf_model_name", "cogsym.declare.registry", None),
    ("describe_model", "cogsym.declare.registry", None),
    ("derive_arm", "cogsym.declare.derive", None),
    ("check_urdf", "cogsym.declare.urdf_tree", None),
    ("build_model", "cogsym.symbolic.model", None),
    ("Toolchain", "cogsym.compile.toolchain", None),
    ("export", "cogsym.buildtool", None),
    ("check_build", "cogsym.compile.builds", None),
    ("ensure_build", "cogsym.compile.builds", None),
    ("default_build_dir", "cogsym.compile.builds", None),
    ("METHODS", "cogsym.control.cbf_qp", None),
    ("Mpc", "cogsym.control.mpc.solver", None),
    ("RtiMpc", "cogsym.control.mpc.rti", None),
    ("StageQp", "cogsym.control.mpc.stage_qp", None),
    ("horizon_reference", "cogsym.control.mpc.controller", None),
    ("robust_feasibility", "cogsym.certify.feasibility", None),
    ("compute_envelope", "cogsym.certify.envelope", None),
    ("inside_envelope", "cogsym.certify.envelope", None),
    ("HUMANS", "cogsym.sim.humans", None),
    ("circle_reference", "cogsym.sim.references", None),
    ("reference_for", "cogsym.sim.references", None),
    ("Scenario", "cogsym.sim.scenarios", None),
    ("initial_state", "cogsym.sim.simulate", None),
    ("ClosedLoop", "cogsym.sim.loop", None),
    ("Signals", "cogsym.sim.loop", None),
    ("LoopLog", "cogsym.sim.loop", None),
    ("read_trajectory", "cogsym.sim.trajectory", "read"),
    ("save_mujoco_plant", "cogsym.sim.mujoco_plant", None),
    ("hard_barrier_minima", "cogsym.study.metrics", None),
    ("hard_barrier_line", "cogsym.study.metrics", None),
    ("true_runs", "cogsym.study.metrics", None),
    ("run_figures", "cogsym.study.figures", None),
    ("arm_figure", "cogsym.study.figures", None),
    ("infeasible_mask", "cogsym.study.worst_case", None),
    ("violation_episodes", "cogsym.study.worst_case", None),
    ("safety_matrix", "cogsym.study.worst_case", None),
    ("summarise_safety", "cogsym.study.worst_case", "summarise"),
    ("campaign_from_dict", "cogsym.campaign.spec", None),
    ("load_campaign", "cogsym.campaign.spec", None),
    ("campaign_model", "cogsym.campaign.runner", "model_for"),
    ("simulate_campaign_row", "cogsym.campaign.runner", "simulate_row"),
    ("read_campaign_row", "cogsym.campaign.store", "read_row"),
    ("verify_campaign", "cogsym.campaign.store", "verify_store"),
    ("forget_campaign_models", "cogsym.campaign.runner", "forget_models"),
)}
__all__ = sorted(_API)


def __getattr__(name: str):
    where = _API.get(name) or _HELPERS.get(name)
    if where is None:
        raise AttributeError(f"module 'cogsym' has no attribute {name!r}; the public names are {', '.join(__all__)}")
    module, attr = where
    if module.startswith("cogsym.campaign."):
        from cogsym.errors import require_extra

        require_extra("campaign", f"cogsym.{name}")
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted((set(globals()) - set(_HELPERS)) | set(__all__))
