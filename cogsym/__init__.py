"""cogsym: robust control-barrier-function shared control with operator attention and trust.

The pipeline, one subpackage per stage (a lower stage never imports a higher one)::

    declare    params, robots, system, barriers, spec (ModelSpec), registry
    symbolic   hocbf (the HOCBF rows), laws (authority, regulator), model (the Function table)
    codegen    functions (CasADi C), step (the C step from templates/), export
    compile    toolchain, builds (hashed, verified), runtime (C or CasADi backend)
    control    base (the Controller interface), cbf_qp (clarabel), fast (the C step), mpc/,
               feasibility (whether any input meets the hard rows)
    sim        scenarios, humans, references, plants, simulate, compiled_loop, trajectory
    study      metrics, figures, paper (`cogsym run`), compare

The names a user needs are here, imported on first use (``import cogsym`` itself
imports nothing heavy, builds nothing and reads no environment)::

    import cogsym
    params = cogsym.Params()
    loaded = cogsym.load(cogsym.model_spec("paper_2link", params))
    step = cogsym.FastStep(loaded, "proposed", tau_h_max=1.0, dt=params.sim.dt_s)
    tr = cogsym.simulate(loaded, params, cogsym.RunSpec("fault", "proposed"))
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> the module that defines it
_API = {
    "Params": "cogsym.declare.params",
    "Robot": "cogsym.declare.robots",
    "PlanarArm": "cogsym.declare.robots",
    "Barrier": "cogsym.declare.barriers",
    "ClassK": "cogsym.declare.barriers",
    "ControlSphere": "cogsym.declare.barriers",
    "UrdfArm": "cogsym.declare.urdf",
    "example_robot_urdf": "cogsym.declare.urdf",
    "ModelSpec": "cogsym.declare.spec",
    "arm_spec": "cogsym.declare.spec",
    "MODELS": "cogsym.declare.registry",
    "model_spec": "cogsym.declare.registry",
    "build_model": "cogsym.symbolic.model",
    "load": "cogsym.compile.runtime",
    "Controller": "cogsym.control.base",
    "StepInputs": "cogsym.control.base",
    "StepResult": "cogsym.control.base",
    "Status": "cogsym.status",
    "CbfQpController": "cogsym.control.cbf_qp",
    "FastStep": "cogsym.control.fast",
    "robust_feasibility": "cogsym.control.feasibility",
    "MpcController": "cogsym.control.mpc.controller",
    "RunSpec": "cogsym.sim.simulate",
    "simulate": "cogsym.sim.simulate",
    "read_trajectory": "cogsym.sim.trajectory",
    "run_study": "cogsym.study.paper",
}
__all__ = sorted(_API)


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'cogsym' has no attribute {name!r}; the public names are {', '.join(__all__)}")
    module = importlib.import_module(_API[name])
    value = getattr(module, "read" if name == "read_trajectory" else name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
