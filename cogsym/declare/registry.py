"""The models that ``build.py`` regenerates: name -> function returning a :class:`ModelSpec`.

``paper_2link`` is the paper's study (Table 1); ``planar_3link`` is a 3-link arm
that keeps every part of cogsym honest about n != 2; ``panda`` (Franka Emika Panda,
7 DOF) and ``ur5`` (Universal Robots UR5, 6 DOF) are real arms read from the URDFs of
the installed ``example-robot-data`` package (``pip install cogsym[robots]``), with their
joint position, speed and torque limits from the URDF. To register another model, add an
entry whose function returns a :class:`~cogsym.declare.spec.ModelSpec`.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import json
from collections.abc import Callable, Mapping
from pathlib import Path

from cogsym.declare.barriers import ControlSphere
from cogsym.declare.params import Params
from cogsym.declare.robots import PlanarArm
from cogsym.errors import ModelError, ParameterError
from cogsym.declare.spec import ModelSpec, arm_spec, paper_spec


def paper_2link(params: Params | None = None) -> ModelSpec:
    """The paper's 2-link arm with barriers (12)-(14) and Table 1's values."""
    return paper_spec("paper_2link", params)


# ASSUMPTION (3-link arm only, not in the paper): link masses, lengths and an
# obstacle chosen so that the same barriers are meaningful for a longer chain.
PLANAR_3LINK = {
    "arm": {"masses_kg": [1.0, 0.7, 0.4], "lengths_m": [0.6, 0.5, 0.4]},
    "safety": {"obstacles_m": [[1.0, 0.6]], "d_safe_m": 0.2},
}


def planar_3link(params: Params | None = None) -> ModelSpec:
    """A 3-link planar arm with the paper's barriers (used to test n = 3)."""
    return paper_spec("planar_3link", Params.from_dict(PLANAR_3LINK, base=params))


# ASSUMPTION (real arms, not in the paper): the paper's study carried to 3-D. Everything an entry does
# not give is derived from the URDF as for any arm (cogsym.declare.derive: joints, inertia-weighted QP,
# Gauss-Newton MPC Hessian, no sampled-data margin, a 1 kHz loop). The end effector follows a
# horizontal circle of 0.15 m radius (period 10 s, as the paper's) that crosses a sphere obstacle of
# 0.05 m radius; it starts on the far side (phase pi). The control spheres cover the tool centre point
# and the hand (gripper); the postures are the makers' usual "ready" poses.
# The UR5's loop runs at 500 Hz (sim.dt_s = 0.002) and the Panda's at 1 kHz, its controller's own
# rate (FCI): the wrists' inertia is small, and a torque held over a longer sample spins a wrist
# joint past its speed limit within the hold.
# The Panda's class-K gains are 20 for its obstacles and joint speed and 40 for its joint limits, not
# the paper's 5: with 5, the human's robust term at 1 N m and the mass margin of +-30 % leave hard
# rows short where the study starts (python examples/robust_budget.py --class-k 5), and with 20 on
# the joint limits the joint-7 limit row and the speed row can ask for opposite accelerations of the
# wrist (python examples/feasibility_certificate.py; tests/test_arms.py holds such a state). The UR5
# keeps cogsym's defaults: none of its rows is short with them (python examples/robust_budget.py --model ur5).
ARMS = {
    "panda": {
        "robot": {"urdf": "panda_description/urdf/panda.urdf", "end_effector": "panda_hand_tcp",
                  "home": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
                  "spheres": [ControlSphere("ee", "panda_hand_tcp", (0.0, 0.0, 0.0), 0.02),
                              ControlSphere("hand", "panda_hand", (0.0, 0.0, 0.06), 0.05)]},
        "params": {
            "safety": {"obstacles_m": [[0.60, 0.03, 0.40]], "d_safe_m": 0.05},
            "scenario": {"ref_center_m": [0.45, 0.0, 0.40], "ref_radius_m": 0.15, "ref_normal": [0.0, 0.0, 1.0],
                         "ref_phase_rad": 3.14159},
            "control": {"class_k_obs": [20.0, 20.0], "class_k_joint": [40.0, 40.0], "class_k_v": 20.0},
        },
    },
    "ur5": {
        "robot": {"urdf": "ur_description/urdf/ur5_robot.urdf", "end_effector": "tool0",
                  "home": [0.0, -1.571, 1.571, -1.571, -1.571, 0.0],
                  "spheres": [ControlSphere("ee", "tool0", (0.0, 0.0, 0.0), 0.03),
                              ControlSphere("wrist", "wrist_3_link", (0.0, 0.0, 0.0), 0.05)]},
        "params": {
            "safety": {"obstacles_m": [[0.60, 0.14, 0.35]], "d_safe_m": 0.05},
            "scenario": {"ref_center_m": [0.45, 0.11, 0.35], "ref_radius_m": 0.15, "ref_normal": [0.0, 0.0, 1.0],
                         "ref_phase_rad": 3.14159},
            "sim": {"dt_s": 0.002},
        },
        # its class-K gains are cogsym's defaults, and a user's values (not derived)
        "free": ("control.class_k_obs", "control.class_k_joint", "control.class_k_v"),
    },
}


def urdf_spec(table: Mapping, params: Params | None = None, *, fixed: Mapping[str, Mapping] | None = None,
              free: tuple[str, ...] = (), name: str | None = None) -> ModelSpec:
    """The model of the arm in the URDF of ``table`` (a ``[robot]`` table: urdf, and optionally
    end_effector, base, joints, home, spheres and ``params``), every choice it does not give derived
    (:func:`cogsym.declare.derive.derive_arm`). The parameters that derivation may set
    (:data:`~cogsym.declare.derive.DERIVED`) come from ``fixed`` (a registry entry's tables),
    ``table["params"]`` and, for the ``free`` ones (``"section.key"``), from ``params``; every other
    is derived, never taken from ``params`` (default Params()), which supplies the rest."""
    return urdf_declaration(table, params, fixed=fixed, free=free, name=name)[0]


def urdf_declaration(table: Mapping, params: Params | None = None, *, fixed: Mapping[str, Mapping] | None = None,
                     free: tuple[str, ...] = (), name: str | None = None):
    """(:func:`urdf_spec`'s model, its :class:`~cogsym.declare.derive.ArmDerivation`, the parameter
    tables that were given rather than derived)."""
    from cogsym.declare.derive import derive_arm, robot_table

    table = robot_table(table)
    chosen: dict[str, dict] = {}
    for tables in (fixed or {}, table.get("params", {})):
        for sec, values in tables.items():
            chosen.setdefault(sec, {}).update(values)
    base = params or Params()
    for item in free:
        sec, key = item.split(".")
        chosen.setdefault(sec, {}).setdefault(key, getattr(getattr(base, sec), key))
    params = Params.from_dict(chosen, base=params)
    d = derive_arm({k: v for k, v in table.items() if k != "params"}, params, chosen)
    final = Params.from_dict(d.params, base=params)
    if name is not None:
        d.arm.name = name
    return arm_spec(name or d.name, d.arm, final, tuple(d.robot["spheres"])), d, chosen


def registered_declaration(name: str, params: Params | None = None):
    """:func:`urdf_declaration` of the arm ``name`` of :data:`ARMS`, from the installed
    example-robot-data URDF."""
    from cogsym.declare.urdf import example_robot_urdf

    arm = ARMS[name]
    table = dict(arm["robot"], urdf=str(example_robot_urdf(arm["robot"]["urdf"])))
    return urdf_declaration(table, params, fixed=arm["params"], free=arm.get("free", ()), name=name)


def urdf_arm(name: str, params: Params | None = None) -> ModelSpec:
    """The arm ``name`` of :data:`ARMS` from the installed example-robot-data URDF."""
    return registered_declaration(name, params)[0]


def redeclared_arm(spec: ModelSpec, params: Params) -> ModelSpec:
    """The registered URDF arm ``spec`` declared again with ``params`` as they are, the values its
    factory sets included (its robot and control spheres reused): how a study varies what the
    factory fixes, such as the class-K gains or the sampled-data margin."""
    from cogsym.declare.urdf import example_robot_urdf

    registered = spec.name in ARMS and Path(getattr(spec.robot, "urdf_path", "")).resolve() == \
        example_robot_urdf(ARMS[spec.name]["robot"]["urdf"]).resolve()
    if not registered:
        raise ParameterError(f"model {spec.name!r} is not a registered URDF arm ({', '.join(ARMS)}, from "
                             "example-robot-data's URDFs); declare it with cogsym.arm_spec and your own parameters")
    return arm_spec(spec.name, spec.robot, params, tuple(ARMS[spec.name]["robot"]["spheres"]))


def panda(params: Params | None = None) -> ModelSpec:
    """The Franka Emika Panda (7 DOF) with sphere obstacles, joint limits, joint speeds and attention."""
    return urdf_arm("panda", params)


def ur5(params: Params | None = None) -> ModelSpec:
    """The Universal Robots UR5 (6 DOF) with sphere obstacles, joint limits, joint speeds and attention."""
    return urdf_arm("ur5", params)


URDF_PREFIX = "urdf:"


def urdf_model_name(table: Mapping) -> str:
    """The model name (``--model``, a campaign's ``models``) of the arm of a ``[robot]`` table: the
    table itself, as ``urdf:{json}`` (control spheres as tables), so that it can be declared again."""
    from cogsym.declare.derive import robot_table

    out = robot_table(table)
    out["urdf"] = str(Path(out["urdf"]).resolve())
    if "spheres" in out:
        out["spheres"] = [{"name": s.name, "frame": s.frame, "offset": list(s.offset), "radius_m": s.radius_m}
                          for s in out["spheres"]]
    return URDF_PREFIX + json.dumps(out, sort_keys=True)


def urdf_table(name: str) -> dict | None:
    """The ``[robot]`` table a model name gives (``urdf:{json}`` or ``path/arm.urdf``), else None."""
    if name.startswith(URDF_PREFIX):
        return json.loads(name[len(URDF_PREFIX):])
    return {"urdf": name} if name.endswith(".urdf") else None


MODELS: dict[str, Callable[..., ModelSpec]] = {"paper_2link": paper_2link, "planar_3link": planar_3link,
                                               "panda": panda, "ur5": ur5}
#: the model every command uses unless told otherwise: the paper's
DEFAULT_MODEL = "paper_2link"


def model_factory(name: str) -> Callable[..., ModelSpec]:
    """The factory of model ``name``: a registered name (:data:`MODELS`), or a user's own
    factory ``function(params) -> ModelSpec`` named ``package.module:function`` (an
    importable module) or ``path/to/file.py:function`` (a file, loaded without touching
    ``sys.path``); or an arm from its URDF alone: ``path/to/arm.urdf``, or
    :func:`urdf_model_name` of a ``[robot]`` table (``urdf:{json}``)."""
    if (table := urdf_table(name)) is not None:
        return lambda params=None: urdf_spec(table, params)
    if ":" in name:
        module_name, _, attr = name.rpartition(":")
        try:
            if module_name.endswith(".py"):
                path = Path(module_name)
                spec = importlib.util.spec_from_file_location(f"cogsym_user_model_{path.stem}", path)
                if spec is None or not path.is_file():
                    raise ImportError(f"no file {path}")
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
            else:
                module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ModelError(f"--model {name}: cannot import {module_name!r} ({exc}); give package.module:function "
                             "for an importable module, or path/to/file.py:function") from None
        except Exception as exc:  # the user's module itself failed: say where, not a traceback of ours
            raise ModelError(f"--model {name}: importing {module_name!r} failed: {type(exc).__name__}: {exc}") from exc
        factory = getattr(module, attr, None)
        if not callable(factory):
            raise ModelError(f"--model {name}: {module_name!r} has no function {attr!r}")
        return factory
    try:
        return MODELS[name]
    except KeyError:
        close = difflib.get_close_matches(name.lower(), list(MODELS), n=1, cutoff=0.6)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ModelError(f"--model {name}: unknown model; {hint}registered models are {', '.join(MODELS)}, "
                         "or give package.module:function for your own") from None


def model_spec(name: str, params: Params | None = None, *, overrides: Mapping[str, Mapping] | None = None) -> ModelSpec:
    """Model ``name`` (see :func:`model_factory`: a registered name, ``path/file.py:function`` or
    ``package.module:function``) declared from the base parameters ``params`` with ``overrides``
    (tables of parameter values, e.g. a ``--config`` file's) on top; its own parameters
    (``spec.params``) are what every command then uses.

    A value of ``overrides`` that the model's factory replaces with its own (a registered arm's
    obstacles, circle, ``sim.dt_s``, ``mpc.hessian`` or ``control.qp_metric``, planar_3link's obstacle
    radius), and any [arm] value but ``gravity_m_s2`` for a robot that is not a PlanarArm (a URDF arm's
    masses and lengths are the URDF's), is refused: a run would silently replace it. The error names
    the value and the way out. (An arm from a URDF alone is :func:`urdf_spec`.)"""
    asked = params if overrides is None else Params.from_dict(overrides, params)
    factory = model_factory(name)
    try:
        spec = factory(asked)
    except (ModelError, ValueError):  # cogsym's own errors (a bad declaration) say what is wrong already
        raise
    except Exception as exc:
        raise ModelError(f"--model {name}: the factory raised {type(exc).__name__}: {exc}") from exc
    if not isinstance(spec, ModelSpec):
        raise ModelError(f"--model {name}: the factory returned {type(spec).__name__}, not a ModelSpec")
    if overrides is not None:
        _refuse_replaced(name, overrides, asked, spec)
    return spec


def _refuse_replaced(name: str, overrides: Mapping[str, Mapping], asked: Params, spec: ModelSpec) -> None:
    """The check of :func:`model_spec`'s ``overrides``: each value given is the one declared."""
    if not isinstance(spec.robot, PlanarArm):
        unused = sorted(set(overrides.get("arm", {})) - {"gravity_m_s2"})
        if unused:
            raise ParameterError(f"model {name!r} is not a planar arm (its robot is a {type(spec.robot).__name__}), "
                                 f"so arm.{unused[0]} would not be used: its masses and lengths come from its own "
                                 "declaration (a URDF's); only arm.gravity_m_s2 applies")
    for sec, values in overrides.items():
        for key in values:
            got, want = getattr(getattr(spec.params, sec), key), getattr(getattr(asked, sec), key)
            if got != want and urdf_table(name) is not None:
                raise ParameterError(f"{sec}.{key} = {want!r}: cogsym derives it for an arm from its URDF ({got!r}); "
                                     f"give it in the arm's [robot] table as params.{sec}.{key} (a --config's own "
                                     "value on the command line is moved there; in a campaign, name the model "
                                     "with cogsym.urdf_model_name of that table)")
            if got != want:
                raise ParameterError(f"model {name!r} sets {sec}.{key} itself ({got!r}), so {want!r} would not be "
                                     "run; declare a model of your own (a factory path/file.py:function, for an "
                                     "arm with cogsym.arm_spec) to vary it")


def describe_model(name: str, params: Params | None = None) -> str:
    """What ``cogsym describe`` prints: for an arm from a URDF, its ``[robot]`` table and the
    parameters derived for it, each with how it was found, as TOML to copy into a ``--config``."""
    from cogsym.declare.derive import DERIVED

    if name in ARMS:
        spec, d, chosen = registered_declaration(name, params)
    elif (table := urdf_table(name)) is not None:
        spec, d, chosen = urdf_declaration(table, params)
    else:
        spec = model_spec(name, params)
        return (f"# model {spec.name}: a {type(spec.robot).__name__} declared by its factory; nothing is derived from a "
                f"URDF.\n# Its parameters: cogsym params --model {name}\n")
    lines = [f"# model {spec.name}: every choice cogsym made for the arm of {d.robot['urdf']}",
             "# (\"given\": by the [robot] table, a --config or the registry; the others derived, cogsym.declare.derive).",
             "# Copy any of it into a --config file and change it.", "", "[robot]"]
    r = d.robot
    for key in ("urdf", "base", "end_effector", "joints", "home"):
        lines += [f"# {d.notes.get(key, 'given')}", f"{key} = {json.dumps(r[key])}"]
        if key == "joints" and "gripper" in d.notes:
            lines.append(f"# {d.notes['gripper']}")
    lines += [f"# {d.notes.get('spheres', 'given')}", "spheres = ["]
    for sp in r["spheres"]:
        lines.append(f'  {{ name = "{sp.name}", frame = "{sp.frame}", offset = {json.dumps(list(sp.offset))}, '
                     f"radius_m = {sp.radius_m!r} }},")
    lines.append("]")
    why = {"sim.dt_s": d.notes.get("sim.dt_s"), "control.class_k_obs": d.notes.get("control.class_k"),
           "control.class_k_joint": d.notes.get("control.class_k"), "control.class_k_v": d.notes.get("control.class_k"),
           "safety.tau_h_max_rule": d.notes.get("safety.tau_h_max_rule")}
    for sec, keys in sorted(DERIVED.items()):
        lines += ["", f"[{sec}]"]
        for key in keys:
            value = getattr(getattr(spec.params, sec), key)
            if key in chosen.get(sec, {}):
                how = "given"
            elif sec in ("scenario", "safety") and key not in ("hold_taylor_order", "tau_h_max_rule"):
                how = f"derived: {d.notes.get('task')}"
            else:
                how = f"derived: {why.get(f'{sec}.{key}') or 'every URDF arm default'}"
            lines.append(f"{key} = {json.dumps(list(value) if isinstance(value, tuple) else value)}  # {how}")
    return "\n".join(lines) + "\n"


