"""The stage-wise QP of the RTI, solved by cogsym's own C (``cogsym_ocp_qp.h``) through cffi.

    minimise   sum_k 1/2 z_k' H_k z_k + g_k' z_k + 1/2 x_N' H_N x_N + g_N' x_N,     z_k = [x_k; u_k]
    subject to x_0 = x0,  x_k+1 = A_k x_k + B_k u_k + c_k,  dlo_k <= D_k z_k <= dup_k,
               zlo <= z <= zup                                                  (k = 0 .. N-1)

by a primal-dual interior point whose Newton systems are solved by a Riccati recursion, stage by
stage (the header states the method, its stopping test and what it reports). :class:`StageQp`
compiles the header and its entry points (``cogsym_ocp_qp.c``) once per build directory
(content-hashed like every build) and solves from numpy arrays; :class:`~cogsym.control.mpc.rti.RtiMpc`
uses it with ``mpc.rti_qp_solver = "riccati"``. Blocks are column-major, stage after stage, as
CasADi's dense outputs are.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cogsym.codegen.step import template
from cogsym.compile.builds import ensure_shared_library, open_library
from cogsym.compile.toolchain import Toolchain
from cogsym.errors import ParameterError

#: what the solver's status codes mean (cogsym_ocp_qp.h)
STATUS = {0: "solved", 1: "iteration limit", 2: "infeasible", 3: "unbounded or not strictly convex",
          4: "numerical failure"}
SOLVED, MAX_ITER, INFEASIBLE, UNBOUNDED, NUMERICAL = range(5)


@dataclass(frozen=True)
class StageQpResult:
    """z = [x_0, u_0, ..., x_N]; pi (N, nx) the dynamics' multipliers; lam the inequalities'
    (per stage: z lower, z upper, row lower, row upper; then x_N lower, upper); residuals of
    stationarity, dynamics, inequalities and the complementarity."""

    status: int
    z: np.ndarray
    pi: np.ndarray
    lam: np.ndarray
    iterations: int
    residuals: np.ndarray

    @property
    def ok(self) -> bool:
        return self.status == SOLVED

    @property
    def message(self) -> str:
        return STATUS.get(self.status, f"status {self.status}")


#: -O3: its loops (columns of A times entries of B) are vectorised at -O3, not at -O2
#: (``python examples/bench_scaling.py`` times the RTI with it)
TOOLCHAIN = Toolchain().at_optimisation("3")


#: the solver's C: the header, its entry points and their declarations (also cffi's cdef)
SOURCES = ("cogsym_ocp_qp.h", "cogsym_ocp_qp_api.h", "cogsym_ocp_qp.c")


def _library(build_dir: str | Path | None, toolchain: Toolchain | None):
    lib = ensure_shared_library("cogsym_ocp_qp", {name: template(name) for name in SOURCES}, build_dir,
                                toolchain or TOOLCHAIN, libs=("-lm", "-lpthread"))
    return open_library(lib, template("cogsym_ocp_qp_api.h"))


class StageQp:
    """The solver for one shape (N stages, nx states, nu inputs, nc rows per stage), its work
    memory allocated once. ``solve`` takes the blocks stacked stage after stage (module docstring)."""

    def __init__(self, N: int, nx: int, nu: int, nc: int, *, max_iter: int = 50, tol: float = 1e-9,
                 build_dir: str | Path | None = None, toolchain: Toolchain | None = None):
        for name, v, least in (("N", N, 1), ("nx", nx, 1), ("nu", nu, 1), ("nc", nc, 0), ("max_iter", max_iter, 1)):
            if int(v) != v or v < least:
                raise ParameterError(f"StageQp: {name} = {v!r}: expected an integer >= {least}")
        if not tol > 0:
            raise ParameterError(f"StageQp: tol = {tol!r}: expected a positive tolerance")
        self.N, self.nx, self.nu, self.nc = int(N), int(nx), int(nu), int(nc)
        self.max_iter, self.tol = int(max_iter), float(tol)
        self.ffi, self.lib = _library(build_dir, toolchain)
        self.nz = self.N * (self.nx + self.nu) + self.nx
        self.ni = self.N * (2 * (self.nx + self.nu) + 2 * self.nc) + 2 * self.nx
        self._work = np.zeros(self.lib.cogsym_ocp_qp_work_size(self.N, self.nx, self.nu, self.nc))
        self._iwork = self.ffi.new("int[]", self.lib.cogsym_ocp_qp_iwork_size(self.N, self.nx, self.nu, self.nc))
        self._iterations = self.ffi.new("int *")
        self._residuals = np.zeros(4)
        n, m, q, c = self.N, self.nx, self.nu, self.nc
        s = m + q
        self.shapes = {"H": n * s * s + m * m, "g": self.nz, "A": n * m * m, "B": n * m * q, "c": n * m,
                       "D": n * c * s, "dlo": n * c, "dup": n * c, "zlo": self.nz, "zup": self.nz, "x0": m}

    def _ptr(self, name: str, arr) -> tuple[np.ndarray, object]:
        a = np.ascontiguousarray(arr, dtype=float).ravel()
        if a.size != self.shapes[name]:
            raise ParameterError(f"StageQp.solve: {name} has {a.size} entries, expected {self.shapes[name]} "
                                 f"(N = {self.N}, nx = {self.nx}, nu = {self.nu}, nc = {self.nc}; blocks stacked stage after stage)")
        return a, self.ffi.cast("double *", self.ffi.from_buffer(a))

    def solve(self, H, g, A, B, c, D, dlo, dup, zlo, zup, x0, z0: np.ndarray | None = None) -> StageQpResult:
        """Solve from the start ``z0`` (else z = 0); x_0 is x0 in either case."""
        keep = {}
        for name, arr in (("H", H), ("g", g), ("A", A), ("B", B), ("c", c), ("D", D), ("dlo", dlo), ("dup", dup),
                          ("zlo", zlo), ("zup", zup), ("x0", x0)):
            keep[name] = self._ptr(name, arr)
        z = np.zeros(self.nz) if z0 is None else np.array(z0, dtype=float).ravel()
        if z.size != self.nz:
            raise ParameterError(f"StageQp.solve: z0 has {z.size} entries, expected {self.nz}")
        pi, lam = np.zeros(self.N * self.nx), np.zeros(self.ni)
        f = self.ffi
        p = lambda a: f.cast("double *", f.from_buffer(a))  # noqa: E731
        status = self.lib.cogsym_ocp_qp_run(
            self.N, self.nx, self.nu, self.nc, *(keep[k][1] for k in ("H", "g", "A", "B", "c", "D", "dlo", "dup",
                                                                      "zlo", "zup", "x0")),
            int(z0 is not None), self.max_iter, self.tol, p(z), p(pi), p(lam), p(self._work), self._iwork, self._iterations,
            p(self._residuals))
        return StageQpResult(int(status), z, pi.reshape(self.N, self.nx), lam, int(self._iterations[0]),
                             self._residuals.copy())


class RtiKernel(StageQp):
    """One real-time iteration in one C call (``cogsym_rti_step``): the stage data by the compiled
    CasADi Functions ``data_names`` of the library at ``data_library`` ((w, p) -> (c, A, B, S, D,
    grad) of the stages before ``half`` and from it on, p of ``npar`` entries,
    :meth:`cogsym.control.mpc.rti.RtiMpc.stage_data`), the second on a thread of its own when ``threads`` is 2, then the QP in dw with the Hessian
    blocks ``H``, and w_bar + dw with the largest violation of the linearised constraints. No
    Python between them and no allocation per call."""

    def __init__(self, N: int, nx: int, nu: int, m: int, npar: int, data_library: str | Path, data_names: list[str],
                 half: int, H: np.ndarray, *, threads: int = 2, max_iter: int = 50, tol: float = 1e-9,
                 build_dir: str | Path | None = None, toolchain: Toolchain | None = None):
        import ctypes

        super().__init__(N, nx, nu, m, max_iter=max_iter, tol=tol, build_dir=build_dir, toolchain=toolchain)
        if len(data_names) != 2 or not 0 < half <= N:
            raise ParameterError(f"RtiKernel: two stage Functions split at 0 < half <= N = {N} expected, "
                                 f"got {len(data_names)} at half = {half}")
        self.half, self.threads, self.npar = int(half), int(threads), int(npar)
        self._H = self._ptr("H", H)
        self._data_lib = ctypes.CDLL(str(data_library))
        f = self.ffi
        self._parts = f.new("cogsym_stage_part[2]")
        self._keep = []
        for part, name in zip(self._parts, data_names):
            sizes = [ctypes.c_longlong() for _ in range(4)]  # arg, res, iw, w
            if getattr(self._data_lib, f"{name}_work")(*(ctypes.byref(v) for v in sizes)):
                raise ParameterError(f"{name}: its work sizes are not available (a cogsym bug)")
            arg, res = f.new("double *[]", max(2, sizes[0].value)), f.new("double *[]", max(6, sizes[1].value))
            iw, w = np.zeros(max(1, sizes[2].value), dtype=np.int64), np.zeros(max(1, sizes[3].value))
            part.f = f.cast("cogsym_stage_data", ctypes.cast(getattr(self._data_lib, name), ctypes.c_void_p).value)
            part.arg, part.res = f.cast("const double **", arg), res
            part.iw, part.w = f.cast("long long *", f.from_buffer(iw)), f.cast("double *", f.from_buffer(w))
            self._keep += [arg, res, iw, w]
        self._blocks = np.zeros(self.lib.cogsym_rti_blocks(self.N, self.nx, self.nu, self.nc))
        self._w = np.zeros(self.nz)
        self._worst = np.zeros(1)
        ptr = lambda a: f.cast("double *", f.from_buffer(a))  # noqa: E731
        self._out = (ptr(self._w), ptr(self._blocks), ptr(self._work), self._iwork, self._iterations,
                     ptr(self._residuals), ptr(self._worst))

    def step(self, w_bar: np.ndarray, P: np.ndarray, lbw: np.ndarray, ubw: np.ndarray) -> tuple[np.ndarray, float, int]:
        """(w_bar + dw, the largest violation of its linearised constraints, the QP's status); a
        status other than :data:`SOLVED` returns violation inf and w_bar."""
        f = self.ffi
        bufs = [np.ascontiguousarray(a, dtype=float).ravel() for a in (w_bar, P, lbw, ubw)]
        for name, b, size in (("w_bar", bufs[0], self.nz), ("P", bufs[1], self.npar), ("lbw", bufs[2], self.nz),
                              ("ubw", bufs[3], self.nz)):
            if b.size != size:
                raise ParameterError(f"RtiKernel.step: {name} has {b.size} entries, expected {size}")
        status = self.lib.cogsym_rti_step(self._parts, self.half, self.threads, self.N, self.nx, self.nu, self.nc,
                                          *(f.cast("double *", f.from_buffer(b)) for b in bufs), self._H[1],
                                          self.max_iter, self.tol, *self._out)
        if status == -1:
            raise ParameterError("the RTI's stage data could not be evaluated (a cogsym bug)")
        if status != SOLVED:
            return bufs[0].copy(), float("inf"), int(status)
        return self._w.copy(), float(self._worst[0]), int(status)
