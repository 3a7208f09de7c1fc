"""A controller model as a declaration: a name, a robot, the parameters and the barriers.

Nothing is derived here: :func:`cogsym.symbolic.model.build_model` turns a
:class:`ModelSpec` into the named CasADi Functions.
"""

from __future__ import annotations

from dataclasses import dataclass

from cogsym.declare.barriers import (
    Barrier,
    ClassK,
    attention_barrier,
    obstacle_barrier,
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


def paper_barriers(params: Params) -> tuple[Barrier, ...]:
    """The paper's barriers (12)-(14): one obstacle row per obstacle, velocity, attention."""
    c, s = params.control, params.safety
    obstacles = tuple(
        obstacle_barrier(
            f"obs{i}",
            center,
            s.d_safe_m,
            (ClassK.linear(c.class_k_obs[0]), ClassK.linear(c.class_k_obs[1])),
            slack_weight=c.rho_obs,
        )
        for i, center in enumerate(s.obstacles_m)
    )
    return obstacles + (
        velocity_barrier(s.v_max_rad_s, ClassK.linear(c.class_k_v), slack_weight=c.rho_v),
        attention_barrier(s.A_min, ClassK.linear(c.class_k_A), slack_weight=c.rho_A),
    )


def paper_spec(name: str = "paper_2link", params: Params | None = None) -> ModelSpec:
    """The paper's study model: a planar arm from ``params.arm`` (Table 1 by default)."""
    params = params or Params()
    return ModelSpec(name, PlanarArm.from_params(name, params.arm), params, paper_barriers(params))
