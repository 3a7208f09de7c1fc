"""The 3-D replay of a run (``cogsym view RUN.npz --out FILE.html``): one HTML file that opens in a
browser from disk, with no server and no request.

The page draws, at the sample the time slider (or the play button) is on:

- the arm: its links' shapes (:mod:`cogsym.view.geometry`: the URDF's meshes, or capsules) at
  their poses at that sample;
- the obstacles (spheres of radius ``safety.d_safe_m``) and the control spheres (a planar arm's
  guarded points), each coloured by its barrier's value h at that sample (the least over its
  obstacles): red where h < 0, orange at h = 0 shading to green at the largest h it takes in
  the run;
- the end-effector path up to that sample, the reference path, and the human's torque about each
  joint: an arrow tau_h,j e_j along the joint's axis e_j (right-hand rule), or for a planar arm,
  seen face on, an arc about the joint (counter-clockwise for tau_h,j > 0);

and beside it, over the whole run, every barrier h_i (each divided by its largest magnitude in the
run, or one barrier as it is), the authority alpha with its target alpha_d, and each joint's human
torque, with a cursor at the slider's time and a table of every barrier's value there.

Frames: the slider steps through :data:`MAX_FRAMES` samples, evenly spaced, and the sample
at which each hard barrier is least (so at most MAX_FRAMES plus one per hard barrier) (the page's "jump to" list goes there).
The plots show every sample by min-max decimation: each of at most :data:`PLOT_BUCKETS`
columns draws the least and the largest value of its samples, so no dip below zero is hidden.

The page is ``templates/replay.html`` with its script ``templates/replay.js``, cogsym's own
(a painter's-algorithm renderer on a 2-D canvas, no WebGL and no library), and the run's
numbers as base64 float32/float64 arrays in a JSON block.
"""

from __future__ import annotations

import base64
import hashlib
import html
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cogsym.errors import CogsymError, ParameterError
from cogsym.files import check_output_file, write_text
from cogsym.sim.trajectory import Trajectory
from cogsym.view.geometry import PlanarGeometry, UrdfGeometry, planar_to_world
from cogsym.view.pages import ascii_page, fill_template, script_json, template

#: the most samples the slider steps through (the page holds every drawn link's pose at each)
MAX_FRAMES = 1200
#: the most columns of each plot (each the least and largest value of its samples)
PLOT_BUCKETS = 1000
#: the longest human-torque arrow, as a share of the size of the scene
TORQUE_ARROW_SHARE = 0.25
#: a planar arm's guarded points have no radius (h keeps the point itself out); drawn with this
#: radius, as a share of the arm's reach, so that they can be seen
POINT_MARKER_SHARE = 0.05

_OBSTACLE_NAME = re.compile(r"^obs(?P<obstacle>\d+)(?:_l(?P<link>\d+)_(?P<percent>\d+))?$")


@dataclass(frozen=True)
class Replay:
    """A written replay: its file, size in bytes, number of frames and what the page notes (what
    could not be drawn as declared, where the arm's description came from)."""

    path: Path
    size: int
    frames: int
    notes: tuple[str, ...]


def check_html_path(path: str | Path) -> Path:
    """``path`` as a Path if it names an ``.html`` file that can be written, else ParameterError."""
    return check_output_file(path, "replay file", (".html", ".htm"))


def write_replay(tr: Trajectory, path: str | Path, *, title: str | None = None) -> Replay:
    """Write the replay of ``tr`` to ``path`` (``.html``, atomically); see the module docstring."""
    path = check_html_path(path)
    page, frames, notes = replay_page(tr, title=title)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, ascii_page(page))
    return Replay(path, path.stat().st_size, frames, tuple(notes))


def replay_page(tr: Trajectory, *, title: str | None = None) -> tuple[str, int, list[str]]:
    """The replay page of ``tr``: its HTML, its number of frames and its notes."""
    data, notes = replay_data(tr)
    meta = tr.meta
    title = title or f"{meta.get('model', 'run')}: {meta.get('label', '')}".rstrip(": ")
    data["notes"] = notes
    values = {"title": html.escape(title), "subtitle": html.escape(_subtitle(meta)), "script": template("replay.js"),
              "data": script_json(data)}
    return fill_template("replay.html", values), data["frames"], notes


def _subtitle(meta: dict) -> str:
    parts = [f"{k} {meta[k]}" for k in ("scenario", "method", "human") if meta.get(k) is not None]
    if meta.get("tau_h_max_Nm") is not None:
        parts.append(f"tau_h_max {meta['tau_h_max_Nm']:g} N m")
    if meta.get("seed") is not None:
        parts.append(f"seed {meta['seed']}")
    if meta.get("mass_scale"):
        parts.append("masses x " + " x ".join(f"{v:.3f}" for v in meta["mass_scale"]))
    if meta.get("plant") not in (None, "model"):
        parts.append(f"plant {meta['plant']}")
    if meta.get("build"):
        parts.append(f"build {meta['build']}")
    return ", ".join(parts)


# ----------------------------------------------------------------------------------------------
# what the page holds


def _b64(a: np.ndarray, dtype=np.float32) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()).decode("ascii")


def _finite(a: np.ndarray) -> np.ndarray:
    """``a`` with NaN and inf as NaN (float32 carries NaN; JSON could not)."""
    a = np.asarray(a, float)
    return np.where(np.isfinite(a), a, np.nan)


def frame_samples(t: np.ndarray, h: np.ndarray, hard: list[bool], max_frames: int = MAX_FRAMES) -> np.ndarray:
    """The samples the slider steps through: all of them up to ``max_frames``, else ``max_frames``
    evenly spaced ones and, for each hard barrier, the sample where it is least."""
    n = len(t)
    if n <= max_frames:
        return np.arange(n)
    grid = np.round(np.linspace(0, n - 1, max_frames)).astype(int)
    worst = [int(np.nanargmin(h[:, j])) for j in range(h.shape[1]) if hard[j] and np.any(np.isfinite(h[:, j]))]
    return np.unique(np.r_[grid, worst])


def buckets(n: int, max_buckets: int = PLOT_BUCKETS) -> np.ndarray:
    """The first sample of each plot column (at most ``max_buckets`` columns of ``n`` samples)."""
    return np.unique(np.round(np.linspace(0, n, min(n, max_buckets) + 1)).astype(int))[:-1]


def min_max(values: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least and largest value of each column (``starts`` from :func:`buckets`) of ``values`` (N,),
    ignoring NaN (NaN where a column has none)."""
    v = _finite(values)
    lo = np.fmin.reduceat(np.where(np.isnan(v), np.inf, v), starts)
    hi = np.fmax.reduceat(np.where(np.isnan(v), -np.inf, v), starts)
    return np.where(np.isfinite(lo), lo, np.nan), np.where(np.isfinite(hi), hi, np.nan)


def arm_of(meta: dict) -> tuple[dict | None, list[dict] | None, list[str]]:
    """The run's robot description (``Robot.describe()``) and control spheres as its trajectory
    records them; for a run that records neither (written before trajectories did), the model
    declared again from ``meta["model"]`` and ``meta["params"]`` (a note says so). ``(None, None,
    notes)`` where that fails too."""
    notes: list[str] = []
    robot, spheres = meta.get("robot"), meta.get("control_spheres")
    if robot is not None and spheres is not None:
        return robot, spheres, notes
    from cogsym.declare.params import Params
    from cogsym.declare.registry import model_spec

    try:
        spec = model_spec(meta["model"], Params.from_dict(meta["params"]))
    except (CogsymError, KeyError, TypeError, ValueError, ImportError) as exc:
        notes.append(f"the run does not record its robot (meta['robot']) and its model {meta.get('model')!r} could "
                     f"not be declared here ({type(exc).__name__}: {exc}): the arm is not drawn; simulate the run "
                     "again with this cogsym to draw it")
        return None, None, notes
    notes.append(f"the run does not record its robot: drawn from model {spec.name!r} declared again from the run's "
                 "parameters")
    robot = spec.robot.describe()
    spheres = [{"barrier": b.name, "name": b.sphere.name, "frame": b.sphere.frame, "offset": list(b.sphere.offset),
                "radius_m": b.sphere.radius_m} for b in spec.barriers if b.sphere is not None]
    return robot, spheres, notes


def geometry_of(meta: dict, robot: dict | None, notes: list[str]):
    """The :mod:`~cogsym.view.geometry` of the run's robot, or None (a note says why)."""
    if robot is None:
        return None
    if robot.get("type") == "PlanarArm":
        return PlanarGeometry(robot["lengths_m"])
    if robot.get("type") != "UrdfArm":
        notes.append(f"the robot is a {robot.get('type')!r}, which the replay cannot draw (it draws PlanarArm and "
                     "UrdfArm robots): only its end-effector path is drawn")
        return None
    urdf = Path(robot["urdf"])
    if not urdf.is_file():
        from cogsym.declare.registry import ARMS
        from cogsym.declare.urdf import example_robot_urdf

        name = meta.get("model")
        if name not in ARMS:
            raise ParameterError(f"the run's URDF {urdf} does not exist here: the replay needs it for the arm's "
                                 "links; put it back there (or view the run where it was made)")
        urdf = example_robot_urdf(ARMS[name]["robot"]["urdf"])
        notes.append(f"the run's URDF {robot['urdf']} does not exist here: drawn from {urdf}")
    geometry = UrdfGeometry(urdf, robot["joints"])
    if robot.get("urdf_sha256"):
        from cogsym.declare.urdf import _fixed_base_urdf  # the text whose digest the run records

        text = _fixed_base_urdf(urdf, tuple(robot["joints"]))[0]
        if hashlib.sha256(text.encode()).hexdigest() != robot["urdf_sha256"]:
            notes.append(f"the URDF {urdf} differs from the one the run was simulated with (its digest): the arm "
                         "may be drawn other than it was")
    return geometry


def control_points(meta: dict, geometry, spheres: list[dict] | None) -> list[dict]:
    """The control spheres to draw: name, frame, offset, radius (m) and their barriers' columns.
    A URDF arm's come from the run's record; a planar arm's are the points its obstacle rows keep
    out (``obs<i>``: the end effector, ``obs<i>_l<link>_<percent>``: that far along the link)."""
    names = list(meta["barriers"])
    out: dict[str, dict] = {}
    if isinstance(geometry, PlanarGeometry):
        kinds = meta.get("barrier_kinds") or ["obstacle" if n.startswith("obs") else "state" for n in names]
        reach = sum(geometry.lengths)
        for j, (name, kind) in enumerate(zip(names, kinds)):
            m = _OBSTACLE_NAME.match(name)
            if kind != "obstacle" or m is None:
                continue
            if m["link"] is None:
                key, frame, offset = "end effector", "end_effector", (0.0, 0.0, 0.0)
            else:
                link = int(m["link"])
                key = f"link {link} at {int(m['percent'])} %"
                frame, offset = f"link{link}", (geometry.lengths[link] * int(m["percent"]) / 100.0, 0.0, 0.0)
            point = out.setdefault(key, {"name": key, "frame": frame, "offset": offset,
                                         "radius": POINT_MARKER_SHARE * reach, "point": True, "barriers": []})
            point["barriers"].append(j)
        return list(out.values())
    for s in spheres or []:
        if s["barrier"] not in names:
            continue
        sphere = out.setdefault(s["name"], {"name": s["name"], "frame": s["frame"], "offset": tuple(s["offset"]),
                                            "radius": float(s["radius_m"]), "point": False, "barriers": []})
        sphere["barriers"].append(names.index(s["barrier"]))
    return list(out.values())


def replay_data(tr: Trajectory) -> tuple[dict[str, Any], list[str]]:
    """What the page's script reads (its JSON block), and the notes of what was not drawn as declared."""
    meta = tr.meta
    names = list(meta["barriers"])
    hard = [bool(v) for v in meta.get("hard", [True] * len(names))]
    t = np.asarray(tr["t"], float)
    h = np.asarray(tr["h"], float).reshape(len(t), -1)
    h_sub = np.asarray(tr.arrays.get("h_substep_min", h), float).reshape(len(t), -1)
    robot, spheres, notes = arm_of(meta)
    geometry = geometry_of(meta, robot, notes)
    k = frame_samples(t, h, hard)
    q = np.asarray(tr["q"], float)[k]
    planar = isinstance(geometry, PlanarGeometry) or np.asarray(tr["p"]).shape[1] == 2

    def world(p: np.ndarray) -> np.ndarray:
        p = _finite(p)
        return planar_to_world(p) if p.shape[1] == 2 else p

    p, p_d = world(np.asarray(tr["p"])[k]), world(np.asarray(tr.arrays.get("p_d", tr["p"]))[k])
    safety = meta.get("params", {}).get("safety", {})
    centres = [np.asarray(c, float) for c in safety.get("obstacles_m", [])]
    obstacles = [{"centre": (planar_to_world(c[None, :2])[0] if len(c) == 2 else c).tolist(),
                  "radius": float(safety.get("d_safe_m", 0.0))} for c in centres]
    data: dict[str, Any] = {"frames": int(len(k)), "samples": int(len(t)), "t": _b64(t[k], np.float64),
                            "sample": _b64(k, np.float64), "up": [0.0, 0.0, 1.0], "planar": bool(planar)}
    points = [p, p_d] + [np.asarray(o["centre"])[None, :] for o in obstacles]
    if geometry is not None:
        poses = geometry.poses(q)  # (F, L, 4, 4)
        packed = np.concatenate([poses[:, :, :3, :3].reshape(len(k), -1, 9), poses[:, :, :3, 3]], axis=2)
        data["links"] = [{"name": link.name, "source": link.source, "vertices": _b64(link.mesh.vertices),
                          "faces": _b64(link.mesh.faces, np.uint32)} for link in geometry.links]
        data["poses"] = _b64(packed)
        for name, why in geometry.skipped.items():
            if why != "no geometry":
                notes.append(f"link {name} is not drawn: {why}")
        points.append(poses[:, :, :3, 3].reshape(-1, 3))
        joint_pos, joint_axis = geometry.joint_axes(q)
        tau = _finite(np.asarray(tr["tau_h"], float)[k])
        data["joints"] = {"n": int(q.shape[1]), "position": _b64(joint_pos), "axis": _b64(joint_axis),
                          "tau_h": _b64(tau)}
        spheres_drawn = []
        for s in control_points(meta, geometry, spheres):
            value = np.min(h[k][:, s["barriers"]], axis=1)
            spheres_drawn.append({"name": s["name"], "radius": s["radius"], "point": s["point"],
                                  "barriers": [names[j] for j in s["barriers"]],
                                  "position": _b64(geometry.point(s["frame"], s["offset"], q)),
                                  "h": _b64(_finite(value)), "h_max": float(np.nanmax(np.r_[value, 0.0]))})
        data["spheres"] = spheres_drawn
    else:
        data["links"], data["spheres"] = [], []
    data["obstacles"] = obstacles
    data["path"], data["reference"] = _b64(p), _b64(p_d)
    cloud = np.concatenate([c for c in points if c.size])
    cloud = cloud[np.all(np.isfinite(cloud), axis=1)]
    lo, hi = (cloud.min(axis=0), cloud.max(axis=0)) if len(cloud) else (np.zeros(3), np.ones(3))
    size = float(np.max(hi - lo)) or 1.0
    data["bounds"] = {"lo": lo.tolist(), "hi": hi.tolist(), "size": size}
    if "joints" in data:
        peak = float(np.nanmax(np.r_[np.abs(_finite(np.asarray(tr["tau_h"], float))).ravel(), 0.0]))
        data["joints"]["scale_m_per_Nm"] = TORQUE_ARROW_SHARE * size / peak if peak > 0 else 0.0
        data["joints"]["arrow_share"] = TORQUE_ARROW_SHARE
    data["barriers"] = {"names": names, "hard": hard, "kinds": meta.get("barrier_kinds"), "h": _b64(_finite(h[k]))}
    data["alpha"] = _b64(_finite(np.asarray(tr["alpha"], float)[k]))
    data["tau_h"] = _b64(_finite(np.asarray(tr["tau_h"], float)[k]))
    data["jump"] = [{"label": f"least h of {names[j]} ({float(np.nanmin(h[:, j])):.4g} at t = {t[i]:.3f} s)",
                     "frame": int(np.searchsorted(k, i))}
                    for j in range(len(names)) if hard[j] and np.any(np.isfinite(h[:, j]))
                    for i in [int(np.nanargmin(h[:, j]))]]
    data["plots"] = _plots(tr, t, h, h_sub, names, hard)
    return data, notes


def _plots(tr: Trajectory, t: np.ndarray, h: np.ndarray, h_sub: np.ndarray, names: list[str],
           hard: list[bool]) -> dict[str, Any]:
    """The plots' columns (:func:`buckets`) and each series' least and largest value in each."""
    starts = buckets(len(t))
    ends = np.r_[starts[1:], len(t)] - 1

    def series(name: str, values: np.ndarray, **extra) -> dict:
        lo, hi = min_max(values, starts)
        return {"name": name, "min": _b64(lo), "max": _b64(hi), **extra}

    barriers = []
    for j, name in enumerate(names):
        scale = float(np.nanmax(np.r_[np.abs(_finite(h[:, j])), 0.0])) or 1.0
        barriers.append(series(name, h[:, j], scale=scale, hard=hard[j]))
    hard_cols = [j for j in range(len(names)) if hard[j]]
    below = np.min(np.minimum(h, h_sub)[:, hard_cols], axis=1) < 0 if hard_cols else np.zeros(len(t), bool)
    alpha = [series("alpha", np.asarray(tr["alpha"], float))]
    if "alpha_d" in tr.arrays:
        alpha.append(series("alpha_d", np.asarray(tr["alpha_d"], float), dash=True))
    tau = np.asarray(tr["tau_h"], float)
    return {"t0": _b64(t[starts], np.float64), "t1": _b64(t[ends], np.float64),
            "t_start": float(t[0]), "t_end": float(t[-1]) if len(t) > 1 else float(t[0]) + 1.0,
            "barriers": barriers, "alpha": alpha,
            "tau_h": [series(f"tau_h[{j}]", tau[:, j]) for j in range(tau.shape[1])],
            "violating": _b64(np.maximum.reduceat(below.astype(float), starts))}


