"""Plants: what the simulated arm does with the held input over one sample.

A plant is any object with ``path(x, u, tau_h, alpha, c_task, f_int, dt, substeps) -> X``,
the states (substeps, nx) at t_k + j dt / substeps, j = 1 .. substeps, with u and tau_h
held (the last row is the next sample's state), and ``end_effector(x) -> p`` (at least
x, y). :class:`ModelPlant` integrates the model's ``plant_xdot`` Function with one RK4
step per sub-step; its ``mass_scale`` makes it an arm whose link masses (and inertias)
are that many times the model's, which is how a plant differs from the controller's
model (``cogsym simulate --plant-config``). A user's plant (another arm, another
integrator) is passed to :func:`cogsym.sim.simulate.simulate` instead.
"""

from __future__ import annotations

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.declare.params import ArmParams, Params, read_toml
from cogsym.errors import ParameterError
from cogsym.integrate import hold_path


class ModelPlant:
    """RK4 of the loaded model's ``plant_xdot`` (link masses ``mass_scale`` times the model's),
    u, tau_h, alpha, C, F_int held over the sample."""

    def __init__(self, loaded: LoadedModel, mass_scale=None):
        n = loaded.model.system.n
        self.mass_scale = check_mass_scale(loaded, mass_scale)
        self._xdot = loaded["plant_xdot"].bind()
        self._xdot.inputs["mass_scale"][:] = self.mass_scale if self.mass_scale is not None else np.ones(n)
        self._kin = loaded["kinematics"].bind()

    def _f(self, x: np.ndarray) -> np.ndarray:
        self._xdot.inputs["x"][:] = x
        self._xdot()
        return self._xdot.outputs["xdot"].copy()

    def path(self, x, u, tau_h, alpha, c_task, f_int, dt: float, substeps: int) -> np.ndarray:
        i = self._xdot.inputs
        i["u"][:], i["tau_h"][:], i["alpha"][:], i["c_task"][:], i["f_int"][:] = u, tau_h, alpha, c_task, f_int
        return np.array(list(hold_path(lambda y, j: self._f(y), x, dt, substeps)))

    def end_effector(self, x) -> np.ndarray:
        self._kin.inputs["x"][:] = x
        self._kin()
        return self._kin.outputs["p"].copy()


def mass_factors(mass_scale, n: int | None = None) -> tuple[float, ...]:
    """``mass_scale`` as a tuple of finite factors > 0, one per link (``n`` of them if given),
    or a ParameterError naming it."""
    try:
        scale = np.asarray(mass_scale, dtype=float)
    except (TypeError, ValueError):
        scale = np.array([np.nan])
    if (scale.ndim != 1 or scale.size == 0 or (n is not None and scale.size != n)
            or not np.all(np.isfinite(scale)) or np.any(scale <= 0)):
        count = f"{n} " if n is not None else ""
        raise ParameterError(f"mass_scale = {mass_scale!r}: expected {count}finite factors > 0, one per link")
    return tuple(float(v) for v in scale)


def check_mass_scale(loaded: LoadedModel, mass_scale) -> tuple[float, ...] | None:
    """``mass_scale`` as a tuple of n positive factors for ``loaded``'s robot (None: the model's masses)."""
    if mass_scale is None:
        return None
    scale = mass_factors(mass_scale, loaded.model.system.n)
    if not loaded.model.spec.robot.has_link_dynamics() and any(v != 1.0 for v in scale):
        raise ParameterError(f"mass_scale = {mass_scale!r}: robot {loaded.model.spec.robot.name!r} does not give "
                             "its per-link dynamics (Robot.link_dynamics), so its plant cannot change the masses")
    return scale


def plant_arm(params: Params, plant_params: Params) -> tuple[tuple[float, ...] | None, bool]:
    """How a plant declared by ``plant_params`` (``--plant-config``) differs from the controller's
    arm: (mass_scale, same_otherwise). When only ``arm.masses_kg`` differ, the plant is the
    controller's model with mass_scale = plant masses / model masses (both loops); any other
    [arm] difference (lengths, gravity, mass model) needs a plant model of its own."""
    a, b = params.arm, plant_params.arm
    if len(a.masses_kg) != len(b.masses_kg):
        raise ParameterError(f"--plant-config: arm.masses_kg has {len(b.masses_kg)} links, the controller's model "
                             f"{len(a.masses_kg)}; the plant must have the same joints")
    scale = tuple(pb / pa for pa, pb in zip(a.masses_kg, b.masses_kg))
    rest = [f for f in ArmParams.__dataclass_fields__ if f != "masses_kg" and getattr(a, f) != getattr(b, f)]
    return (None if all(s == 1.0 for s in scale) else scale), not rest


def plant_from_config(loaded: LoadedModel, path, factory, *, backend: str = "c", build_dir=None):
    """The plant of ``--plant-config FILE.toml`` (an ``[arm]`` table overriding the arm values of the
    controller's model ``loaded`` for the plant only): ``(mass_scale, None)`` when only the masses differ (the
    controller's own model with other masses, both loops), else ``(None, ModelPlant)`` of a
    model built from ``factory`` with the plant's arm (Python loop). ``factory(params)`` is the
    model's factory (a ModelSpec from parameters)."""
    from cogsym.compile.runtime import load

    params = loaded.params
    try:
        data = read_toml(path)
    except ParameterError as exc:
        raise ParameterError(f"--plant-config: {exc}") from None
    other = sorted(set(data) - {"arm"})
    if other:
        raise ParameterError(f"--plant-config {path}: only an [arm] table is allowed (the plant's masses, lengths, "
                             f"gravity, mass model); found [{'], ['.join(other)}]")
    try:
        plant_params = Params.from_dict(data, base=params)
    except ParameterError as exc:
        raise ParameterError(f"--plant-config {path}: {exc}") from None
    scale, same_otherwise = plant_arm(params, plant_params)
    if same_otherwise:
        return scale, None
    spec = factory(plant_params)
    if spec.params.arm != plant_params.arm:
        raise ParameterError(f"--plant-config {path}: the model's factory sets its own [arm] (for example "
                             "planar_3link's), so it cannot build a plant with other lengths or another mass "
                             "model; give only arm.masses_kg, or a model factory of your own")
    return None, ModelPlant(load(spec, backend=backend, build_dir=build_dir))
