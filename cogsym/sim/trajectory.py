"""A simulated run: named arrays plus JSON metadata, re-checkable without cogsym.

Arrays have the time axis first (N samples). The required set is
``t, q, qd, A, T, alpha, alpha_d, P, tau_r, u_A, tau_h, h_obs, h_v, h_A,
delta_obs, delta_v, slack`` (slack has one column per barrier, in the order of
``meta["barriers"]``); runs also carry the reference, the QP data of every step
(``rows_A`` (N, m, nu), ``rows_b``, ``residual``, ``delta``, ``u_nom``: in memory and in a
``full`` file) and the solver's report.

Files: ``.npz`` (default, compressed) stores each array under its name and the metadata as
the JSON string ``meta_json``. So that a 30 s run of a 7-joint arm at 1 kHz is a file to keep,
it leaves out the step's QP data (:data:`FILE_LEFT_OUT`) and keeps every float array but ``t`` in
float32 (7 significant digits), the barriers (``h...``) rounded down, so that a barrier read
from the file is never above the run's and no violation is lost, each 2-D array column by
column (numpy's Fortran order, which ``numpy.load`` reads as it reads any other);
``write(path, full=True)`` keeps everything as it was (a step then re-runs from the file to
the last digit). ``.csv`` writes one column per scalar entry
(``q[0]``, ``rows_A[0,1]``, ...) after a first line ``# meta: {json}``.
Both read back with :func:`read` (or numpy/pandas and ``json`` alone).

A file is written atomically (:mod:`cogsym.files`): under its final name it is whole
or absent. :func:`read` checks what it reads: a damaged file, or one missing an
array that its metadata lists (or a required one), or arrays of different
lengths, is a :class:`~cogsym.errors.ParameterError` naming the file and what is wrong.
"""

from __future__ import annotations

import csv
import json
import math
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cogsym.control.base import StepInputs
from cogsym.errors import ParameterError
from cogsym.files import atomic_open, check_output_file
from cogsym.interrupts import interrupt_in

#: arrays an ``.npz`` file leaves out unless written ``full``: the step's QP data (its rows, (N, m, nu)
#: and (N, m), their residuals at the input, the robust margins delta and the nominal input), which no
#: command reads and the build computes again from the step's inputs (:meth:`Trajectory.step_inputs`)
FILE_LEFT_OUT = ("rows_A", "rows_b", "residual", "delta", "u_nom")

REQUIRED = (
    "t", "q", "qd", "A", "T", "alpha", "alpha_d", "P", "tau_r", "u_A", "tau_h",
    "h_obs", "h_v", "h_A", "delta_obs", "delta_v", "slack", "h_substep_min", "h_obs_substep_min",
)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _dumps(meta: dict) -> str:
    # json writes inf as Infinity (read back by Python's json); keep it so.
    return json.dumps(meta, sort_keys=True, default=_json_default)


@dataclass
class Trajectory:
    """One simulated run (what :func:`cogsym.sim.simulate.simulate` returns): ``arrays``, one row
    per sample (``tr["q"]`` (N, n), ``tr["h"]`` (N, m), ``tr["h_substep_min"]``, ``tr["status"]``, ...:
    :data:`REQUIRED`), and ``meta``, what the run was (model, build, method, bounds, parameters,
    envelope verdict). :meth:`write` keeps it as ``.npz`` or ``.csv``; :func:`read` reads it back."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    @property
    def hard(self) -> np.ndarray:
        """Per barrier (``meta["barriers"]``'s order), whether it is hard (bool (m,))."""
        return np.array(self.meta["hard"], bool)

    @property
    def dt(self) -> float:
        return float(self.meta["dt_s"])

    def step_inputs(self, k: int) -> StepInputs:
        """The inputs of the control step at sample k."""
        x = np.concatenate([self["q"][k], self["qd"][k], [self["A"][k], self["T"][k]]])
        return StepInputs(x, float(self["alpha"][k]), float(self["c_task"][k]), float(self["f_int"][k]),
                          bool(self["disturbed"][k]), self["q_d"][k], self["qd_d"][k], self["qdd_d"][k], k)

    def write(self, path: str | Path, *, full: bool = False) -> Path:
        """Write to ``path`` (``.npz`` or ``.csv``; parent directories are created), atomically; an
        ``.npz`` as the module docstring says, every array as it is with ``full``."""
        path = check_path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".csv":
            _write_csv(self, path)
        else:
            arrays, meta = (self.arrays, self.meta) if full else _kept(self)
            with atomic_open(path, "wb") as fh:
                try:
                    np.savez_compressed(fh, meta_json=np.array(_dumps(meta)), **arrays)
                except ValueError as exc:
                    # an interrupt inside numpy's zip writer surfaces as the ValueError of its
                    # cleanup ("Can't close the ZIP file while there is an open writing handle"),
                    # which would hide the Ctrl-C from the caller: give the interrupt back
                    interrupt = interrupt_in(exc.__context__)
                    if interrupt is not None:
                        raise interrupt from exc
                    raise
        return path


def _kept(tr: Trajectory) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and metadata an ``.npz`` file keeps (module docstring)."""
    arrays = {}
    for k, v in tr.arrays.items():
        v = np.asarray(v)
        if k in FILE_LEFT_OUT:
            continue
        if v.dtype == np.float64 and k != "t":
            low = v.astype(np.float32)
            if k.startswith("h"):  # rounded down: never above the run's value
                up = low > v
                low[up] = np.nextafter(low[up], np.float32(-np.inf))
            v = low
        arrays[k] = np.asfortranarray(v) if v.ndim > 1 else v  # each column's samples together: they compress
    meta = dict(tr.meta)
    if isinstance(meta.get("dtypes"), dict):
        meta["dtypes"] = {k: str(a.dtype) for k, a in arrays.items()}
    meta["file"] = {"left_out": [k for k in FILE_LEFT_OUT if k in tr.arrays], "float32": True}
    return arrays, meta


def check_path(path: str | Path) -> Path:
    """``path`` as a Path if it names a trajectory file (``.npz`` or ``.csv``) that can be
    written, else ParameterError (:func:`cogsym.files.check_output_file`). Nothing is created."""
    return check_output_file(path, "trajectory file", (".npz", ".csv"))


def read(path: str | Path) -> Trajectory:
    """Read a trajectory written by :meth:`Trajectory.write`, checking that it is whole."""
    path = Path(path)
    if path.suffix == ".csv":
        tr = _read_csv(path)
    else:
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta_json"]))
                arrays = {k: data[k] for k in data.files if k != "meta_json"}
        except FileNotFoundError:
            raise ParameterError(f"trajectory file {path} does not exist") from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise ParameterError(f"trajectory file {path} is damaged or not a cogsym trajectory: {exc}") from None
        tr = Trajectory(arrays, meta)
    _check_whole(path, tr)
    return tr


def _check_whole(path: Path, tr: Trajectory) -> None:
    """Every array the metadata lists (``meta["dtypes"]``) and every required one is
    present, and all have the same number of samples."""
    if not isinstance(tr.meta, dict):
        raise ParameterError(f"trajectory file {path}: its metadata is not a JSON object")
    listed = tr.meta.get("dtypes")
    if not isinstance(listed, dict):
        raise ParameterError(f"trajectory file {path}: its metadata has no list of arrays (meta['dtypes'])")
    missing = [k for k in (*REQUIRED, *listed) if k not in tr.arrays]
    if missing:
        raise ParameterError(f"trajectory file {path} is incomplete: missing array(s) {', '.join(dict.fromkeys(missing))}")
    lengths = {k: len(v) for k, v in tr.arrays.items() if np.ndim(v) > 0}
    n = lengths.get("t")
    short = [f"{k} ({m})" for k, m in lengths.items() if m != n]
    if short:
        raise ParameterError(f"trajectory file {path}: arrays of another length than t ({n} samples): {', '.join(short)}")


def _columns(name: str, arr: np.ndarray):
    if arr.ndim == 1:
        yield name, arr
        return
    for idx in np.ndindex(*arr.shape[1:]):
        yield f"{name}[{','.join(map(str, idx))}]", arr[(slice(None), *idx)]


def _write_csv(traj: Trajectory, path: Path) -> None:
    cols = [c for name, arr in traj.arrays.items() for c in _columns(name, np.asarray(arr))]
    with atomic_open(path, "w", newline="") as fh:
        fh.write(f"# meta: {_dumps(traj.meta)}\n")
        w = csv.writer(fh)
        w.writerow([c for c, _ in cols])
        data = [v for _, v in cols]
        for k in range(len(data[0]) if data else 0):
            w.writerow([_fmt(v[k]) for v in data])


def _fmt(v) -> str:
    if isinstance(v, (np.floating, float)):
        return repr(float(v)) if math.isfinite(v) else str(float(v))
    if isinstance(v, (np.bool_, bool)):
        return "1" if v else "0"
    return str(v)


_COL = re.compile(r"^(?P<name>[^\[]+)(\[(?P<idx>[0-9,]+)\])?$")


def _read_csv(path: Path) -> Trajectory:
    try:
        with path.open(newline="") as fh:
            first = fh.readline()
            if not first.startswith("# meta: "):
                raise ParameterError(f"{path}: not a cogsym trajectory (first line must be '# meta: {{...}}')")
            meta = json.loads(first[len("# meta: "):])
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise ParameterError(f"trajectory file {path} does not exist") from None
    except (OSError, ValueError) as exc:
        raise ParameterError(f"trajectory file {path} is damaged or not a cogsym trajectory: {exc}") from None
    if not rows or any(len(r) != len(rows[0]) for r in rows):
        raise ParameterError(f"trajectory file {path} is damaged: rows of different lengths (a cut-off file?)")
    if not isinstance(meta, dict):
        raise ParameterError(f"trajectory file {path}: its metadata is not a JSON object")
    try:
        return Trajectory(_csv_arrays(rows, meta), meta)
    except (ValueError, TypeError, KeyError, IndexError) as exc:
        raise ParameterError(f"trajectory file {path} is damaged or not a cogsym trajectory: {exc}") from None


def _csv_arrays(rows: list[list[str]], meta: dict) -> dict[str, np.ndarray]:
    header, body = rows[0], rows[1:]
    columns = list(zip(*body)) if body else [()] * len(header)
    groups: dict[str, list[tuple[tuple[int, ...], tuple[str, ...]]]] = {}
    for col, values in zip(header, columns):
        m = _COL.match(col)
        if m is None:
            raise ValueError(f"column {col!r} is not a name or name[i,j]")
        idx = tuple(int(i) for i in m["idx"].split(",")) if m["idx"] else ()
        groups.setdefault(m["name"], []).append((idx, values))
    kinds = meta.get("dtypes", {})
    arrays = {}
    for name, parts in groups.items():
        dtype = np.dtype(kinds.get(name, "float64"))
        conv = (lambda s: s == "1") if dtype == bool else (str if dtype.kind == "U" else float)
        if parts[0][0] == ():
            arrays[name] = np.array([conv(v) for v in parts[0][1]], dtype=dtype)
            continue
        shape = tuple(max(i[d] for i, _ in parts) + 1 for d in range(len(parts[0][0])))
        arr = np.empty((len(body), *shape), dtype=dtype)
        for idx, values in parts:
            arr[(slice(None), *idx)] = [conv(v) for v in values]
        arrays[name] = arr
    return arrays
