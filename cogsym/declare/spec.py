"""A controller model as a declaration: a name, a robot, the parameters and the barriers.

Nothing is derived here: :func:`cogsym.symbolic.model.build_model` turns a
:class:`ModelSpec` into the named CasADi Functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cogsym.declare.barriers import (
    Barrier,
    ClassK,
    ControlSphere,
    attention_barrier,
    joint_limit_barrier,
    joint_speed_barrier,
    obstacle_barrier,
    sphere_obstacle_barrier,
    velocity_barrier,
)
from cogsym.declare.params import Params
from cogsym.declare.robots import PlanarArm, Robot
from cogsym.errors import ModelError


@dataclass(frozen=True)
class ModelSpec:
    """Declaration of a controller model; nothing is derived until :func:`build_model`."""

    name: str
    robot: Robot
    params: Params
    barriers: tuple[Barrier, ...]

    def __post_init__(self) -> None:
        if not (self.name.isidentifier() and self.name.isascii() and self.name == self.name.lower()):
            raise ModelError(f"model name {self.name!r} must be a lower-case ASCII identifier (it prefixes C symbols)")
        names = [b.name for b in self.barriers]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ModelError(f"model {self.name!r}: barrier names must be unique, repeated: {sorted(dup)}")
        if not self.barriers:
            raise ModelError(f"model {self.name!r}: declare at least one barrier")


def link_points(n: int, which: str) -> tuple[tuple[int, float], ...]:
    """The points (link, fraction along it) of an n-link planar arm that ``safety.obstacle_points``
    keeps out of the obstacles besides the end effector: for "links", each joint after the base and
    the midpoint of each link after the first; none for "end_effector"."""
    if which == "end_effector":
        return ()
    return tuple((i, 1.0) for i in range(n - 1)) + tuple((i, 0.5) for i in range(1, n))


def paper_barriers(params: Params) -> tuple[Barrier, ...]:
    """The paper's barriers (12)-(14): one obstacle row per obstacle (and per point of
    :func:`link_points`, ``obs<i>_l<link>_<percent>``), a joint-limit row per finite range of
    ``arm.joint_limits_rad`` (``q<j>``), velocity, attention."""
    c, s = params.control, params.safety
    if any(len(center) != 2 for center in s.obstacles_m):
        raise ModelError(f"safety.obstacles_m = {s.obstacles_m}: a planar arm takes [x, y] centres")
    k_obs = (ClassK.linear(c.class_k_obs[0]), ClassK.linear(c.class_k_obs[1]))
    points = link_points(len(params.arm.masses_kg), s.obstacle_points)
    obstacles = ()
    for i, center in enumerate(s.obstacles_m):
        obstacles += (obstacle_barrier(f"obs{i}", center, s.d_safe_m, k_obs, slack_weight=c.rho_obs),)
        obstacles += tuple(obstacle_barrier(f"obs{i}_l{link}_{round(100 * frac)}", center, s.d_safe_m, k_obs,
                                            slack_weight=c.rho_obs, point=(link, frac)) for link, frac in points)
    k_joint = (ClassK.linear(c.class_k_joint[0]), ClassK.linear(c.class_k_joint[1]))
    joints = tuple(joint_limit_barrier(f"q{j}", j, lo, hi, k_joint, slack_weight=c.rho_obs)
                   for j, (lo, hi) in enumerate(params.arm.joint_limits_rad) if math.isfinite(lo) and math.isfinite(hi))
    return obstacles + joints + (
        velocity_barrier(s.v_max_rad_s, ClassK.linear(c.class_k_v), slack_weight=c.rho_v),
        attention_barrier(s.A_min, ClassK.linear(c.class_k_A), slack_weight=c.rho_A),
    )


def paper_spec(name: str = "paper_2link", params: Params | None = None) -> ModelSpec:
    """The paper's study model: a planar arm from ``params.arm`` (Table 1 by default)."""
    params = params or Params()
    return ModelSpec(name, PlanarArm.from_params(name, params.arm), params, paper_barriers(params))


def arm_barriers(robot: Robot, params: Params, spheres: tuple[ControlSphere, ...]) -> tuple[Barrier, ...]:
    """The barriers of an arm in 3-D: every obstacle sphere (``safety.obstacles_m``, radius
    ``safety.d_safe_m``) against every control sphere, each finite joint range (URDF), every
    joint's speed below min(URDF limit, ``safety.v_max_rad_s``) as one row, and attention (14)."""
    c, s = params.control, params.safety
    if not spheres:
        raise ModelError(f"robot {robot.name!r}: declare at least one control sphere (the end effector's)")
    if any(len(center) != 3 for center in s.obstacles_m):
        raise ModelError(f"safety.obstacles_m = {s.obstacles_m}: an arm in 3-D takes [x, y, z] sphere centres")
    limits = robot.joint_limits()
    if limits is None:
        raise ModelError(f"robot {robot.name!r} gives no joint limits (Robot.joint_limits); declare it from a URDF")
    names = [sp.name for sp in spheres]
    if len(set(names)) != len(names):
        raise ModelError(f"robot {robot.name!r}: control sphere names must be unique, got {names}")
    k_obs = (ClassK.linear(c.class_k_obs[0]), ClassK.linear(c.class_k_obs[1]))
    k_joint = (ClassK.linear(c.class_k_joint[0]), ClassK.linear(c.class_k_joint[1]))
    out = [sphere_obstacle_barrier(f"obs{i}_{sp.name}", sp, center, s.d_safe_m, k_obs, slack_weight=c.rho_obs)
           for i, center in enumerate(s.obstacles_m) for sp in spheres]
    out += [joint_limit_barrier(f"q{j}", j, lo, hi, k_joint, slack_weight=c.rho_obs)
            for j, (lo, hi) in enumerate(zip(limits.lower, limits.upper)) if math.isfinite(lo) and math.isfinite(hi)]
    speeds = [min(v, s.v_max_rad_s) for v in limits.velocity]
    out.append(joint_speed_barrier(speeds, ClassK.linear(c.class_k_v), slack_weight=c.rho_v))
    out.append(attention_barrier(s.A_min, ClassK.linear(c.class_k_A), slack_weight=c.rho_A))
    return tuple(out)


def arm_spec(name: str, robot: Robot, params: Params, spheres: tuple[ControlSphere, ...]) -> ModelSpec:
    """A controller model of an arm in 3-D (a robot from a URDF) with :func:`arm_barriers`."""
    return ModelSpec(name, robot, params, arm_barriers(robot, params, tuple(spheres)))
