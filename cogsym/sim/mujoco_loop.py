"""The whole closed loop in C against MuJoCo's plant: ``<m>_simulate_mujoco`` (see
:mod:`cogsym.codegen.mujoco_loop`), called through MuJoCo's C API.

:class:`MujocoLoop` builds (or reuses) the model's loop library, opens its plant and runs one
scenario, returning the same per-step log as the Python loop with
:class:`~cogsym.sim.mujoco_plant.MujocoPlant` (and as :func:`~cogsym.sim.compiled_loop.run_compiled`).

The plant given as a :class:`~cogsym.sim.mujoco_plant.MujocoPlant` is passed to C as MuJoCo's binary
model (MJB) of that plant, so the C loop steps the very model the Python loop steps (its masses
scaled, its passive forces and constraints off, its constants set): the two loops agree to
round-off. MJCF text (:func:`~cogsym.sim.mujoco_plant.mujoco_plant_xml`, a user's file) is read
as it stands; MuJoCo writes MJCF numbers to 6 significant digits, so that plant differs from the
Python loop's by as much.
"""

from __future__ import annotations

import numpy as np

from cogsym.codegen.mujoco_loop import MODEL_CALLS, mujoco_link_flags, mujoco_loop_cdef, mujoco_loop_sources
from cogsym.codegen.step import HUMAN_CODES, METHOD_CODES
from cogsym.compile.builds import SharedLibrary, ensure_shared_library, open_library
from cogsym.compile.runtime import LoadedModel
from cogsym.compile.toolchain import Toolchain
from cogsym.control.fast import CompiledModel
from cogsym.errors import ModelError, ParameterError
from cogsym.sim.compiled_loop import compiled_log
from cogsym.sim.humans import FEEDBACK_HUMANS
from cogsym.sim.loop import LoopLog


def mujoco_loop_library(loaded: LoadedModel, toolchain: Toolchain | None = None) -> SharedLibrary:
    """The model's compiled MuJoCo loop under its build directory: reused when it verifies, else compiled."""
    name, files = mujoco_loop_sources(loaded.model)
    header = f"{loaded.model.name}_step.h"
    if loaded.build is None or files[header] != loaded.build.source.files.get(header):
        raise ModelError(f"model {loaded.model.name!r}: the compiled MuJoCo loop needs the model's compiled build "
                         "(backend='c') with the step header it generates now")
    includes, libs = mujoco_link_flags()
    return ensure_shared_library(name, files, loaded.build_dir, toolchain, includes=includes, libs=libs)


class MujocoLoop:
    """``loaded``'s closed loop in C with the arm integrated by MuJoCo: ``plant`` is a
    :class:`~cogsym.sim.mujoco_plant.MujocoPlant` (its MuJoCo model exactly) or MJCF / URDF text.

    ``library`` is the loop's build (``library.reused`` says whether it was compiled now)."""

    def __init__(self, loaded: LoadedModel, plant, *, toolchain: Toolchain | None = None):
        from cogsym.sim.mujoco_plant import MujocoPlant

        self.compiled = c = CompiledModel(loaded)
        self.library = mujoco_loop_library(loaded, toolchain)
        self.ffi, self.lib = open_library(self.library, mujoco_loop_cdef(loaded.model))
        m, ffi = c.name, self.ffi
        if isinstance(plant, MujocoPlant):
            import mujoco

            data = np.zeros(mujoco.mj_sizeModel(plant.model), dtype=np.uint8)
            mujoco.mj_saveModel(plant.model, None, data)
            data, binary, what = data.tobytes(), 1, "its MuJoCo model"
        elif isinstance(plant, str):
            data, binary, what = plant.encode(), 0, "the MJCF text given"
        else:
            raise ParameterError(f"plant: expected a MujocoPlant or MJCF text, got a {type(plant).__name__}")
        error = ffi.new("char[]", 1000)
        handle = getattr(self.lib, f"{m}_mujoco_open")(data, len(data), binary, error, 1000)
        if handle == ffi.NULL:
            raise ModelError(f"model {m!r}: the compiled MuJoCo loop cannot open {what}: {ffi.string(error).decode()}")
        self._plant = ffi.gc(handle, getattr(self.lib, f"{m}_mujoco_close"))
        # the model's build (loaded already: the same library) for the addresses of the calls the loop makes
        self._build = ffi.dlopen(str(loaded.build.library.resolve()))
        self._calls = ffi.new(f"{m}_model_calls *")
        for field in MODEL_CALLS:
            setattr(self._calls, field, getattr(self._build, f"{m}_{field}"))
        self._work = ffi.cast("void *", int(c.ffi.cast("uintptr_t", c.work)))
        self._simulate = getattr(self.lib, f"{m}_simulate_mujoco")

    def run(self, run, dt: float, substeps: int, x0, alpha0, signals) -> LoopLog:
        """Run ``run`` (a :class:`~cogsym.sim.simulate.RunSpec`; its ``mass_scale`` is the plant's
        business) on ``signals``; the :class:`~cogsym.sim.loop.LoopLog` of
        :func:`~cogsym.sim.compiled_loop.run_compiled`, ``diverged_at = k`` if during step k the
        state became non-finite or MuJoCo flagged it."""
        c, ffi = self.compiled, self.ffi
        lay = c.layout
        ref = signals.reference
        N, n = len(signals.c_task), lay.n
        arrays = [np.ascontiguousarray(a, dtype=float) for a in
                  (x0, signals.c_task, signals.f_int, signals.disturbed, ref.q_d, ref.qd_d, ref.qdd_d, signals.tau_h)]
        logs = [np.zeros(shape) for shape in ((N, lay.nx), (N, lay.n_out), (N, lay.dim_p), (N, n), (N, lay.m))]

        def ptr(a: np.ndarray):
            return ffi.cast("double *", ffi.from_buffer(a))

        human = HUMAN_CODES["worst-case" if run.human in FEEDBACK_HUMANS else "series"]
        rc = self._simulate(self._plant, self._calls, N, dt, run.tau_h_max, METHOD_CODES[run.method], human,
                            int(substeps), ptr(arrays[0]), float(alpha0), *(ptr(a) for a in arrays[1:]),
                            *(ptr(a) for a in logs), self._work)
        if rc > 0:
            raise ParameterError(f"substeps = {substeps!r}: expected an integer >= 1")
        return compiled_log(c, run, rc, *logs)
