"""The 3-D replay of a run (cogsym view, simulate --view) and a campaign's report.html, checked in
Python and in a real browser.

In Python: the replay's forward kinematics against the models' own (CasADi frames of the URDF arms,
the planar arm's end effector and link points), the STL reader and the mesh budget, what a page
holds (every sample's least barrier value, each hard barrier's worst sample among the frames), a
run written before trajectories recorded their robot, and the command line.

In headless Chromium (Debian's chromium package, driven by playwright through its
``executable_path``; skipped where either is missing): the replay of a Panda run is one file under
10 MB that loads with no request but its own file and no console error; moving the
slider moves a link to the pose Python computes for that sample and the barrier cursor to that
time; play advances it; the campaign page sorts its tables and links replays that open.
"""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import struct
from pathlib import Path

import casadi as cs
import numpy as np
import pytest

from cogsym.cli import main
from cogsym.compile.runtime import load
from cogsym.declare.params import Params
from cogsym.declare.registry import model_spec
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.sim.trajectory import Trajectory, read
from cogsym.declare.urdf_tree import read_mesh
from cogsym.errors import ModelError
from cogsym.view.geometry import MAX_FACES, Mesh, PlanarGeometry, UrdfGeometry, planar_to_world, simplified, sphere_mesh
from cogsym.view.pages import template
from cogsym.view.replay import MAX_FRAMES, frame_samples, replay_data, write_replay

#: the numpy forward kinematics and adam's CasADi frames multiply the same joint transforms in
#: double precision: they agree to round-off (3e-16 seen), and a wrong axis or origin moves a frame
#: by centimetres
FK_TOL = 1e-12
#: the page stores poses and positions as float32: 2^-24 relative, 1e-6 m on an arm of 1 m
FLOAT32_TOL = 1e-6
#: the replay of a Panda run stays small enough to send and keep
SIZE_BUDGET_BYTES = 10_000_000
#: a short Panda run: longer than MAX_FRAMES samples at its 1 kHz, so that its page is as large as
#: a run of any length (frames and plot columns are capped) and the frames are a selection
PANDA_T_S = 1.5
PLANAR_T_S = 2.0
#: the headless Chromium of tests (the flags keep it off the network: no component updates, sync
#: or first-run checks, which this machine's closed network refuses)
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def _f32(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), "<f4").astype(float)


def _f64(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), "<f8")


@pytest.fixture(scope="module")
def planar_run(tmp_path_factory, build_dir) -> Path:
    """A 2 s run of the paper's arm with the sine human, written to a file."""
    params = Params.from_dict({"sim": {"T_total_s": PLANAR_T_S}})
    loaded = load(model_spec("paper_2link", params), build_dir=build_dir)
    tr = simulate(loaded, params, RunSpec("disturbance", "proposed"))
    return tr.write(tmp_path_factory.mktemp("planar") / "run.npz")


@pytest.fixture(scope="module")
def panda_run(tmp_path_factory) -> Path:
    """A short Panda run against the worst-case human, by ``cogsym simulate ... --view`` (the Panda's
    build is the one tests/test_arms.py uses, in the default build directory)."""
    pytest.importorskip("adam", reason="adam is not installed (pip install 'cogsym[robots]')")
    folder = tmp_path_factory.mktemp("panda")
    config = folder / "short.toml"
    config.write_text(f"[sim]\nT_total_s = {PANDA_T_S}\n")
    run = folder / "run.npz"
    assert main(["simulate", "--model", "panda", "--human", "worst-case", "--config", str(config), "--no-envelope",
                 "--out", str(run), "--view"]) == 0
    return run


def test_a_7_joint_runs_file_is_sized_to_keep_and_read_by_every_command(panda_run, tmp_path):
    """The file of a 30 s run of the Panda at 1 kHz is at most 10 MB: the run here is 1.5 s, and its size per
    sample, the fixed part of the file (metadata, zip headers) included, times 30,000 samples is the bound
    checked. The file still makes the metrics, the figures and the replay."""
    from cogsym.study.metrics import run_metrics

    tr = read(panda_run)
    per_sample = panda_run.stat().st_size / len(tr["t"])
    assert per_sample * 30_000 <= 10e6, f"{per_sample * 30_000 / 1e6:.2f} MB for 30 s"
    assert "rows_A" not in tr.arrays and tr["q"].dtype == np.float32 and tr["t"].dtype == np.float64
    assert run_metrics(tr)["hard_violations_substep"] == 0
    assert main(["plot", str(panda_run), "--out", str(tmp_path)]) == 0


def test_a_kept_file_rounds_barriers_down_and_a_full_one_keeps_every_digit(tmp_path):
    """float32 rounds about half of the values up: rounded down, no barrier read from the file is above the
    run's, so no violation is lost; full=True keeps every array as it was."""
    from cogsym.sim.trajectory import FILE_LEFT_OUT, REQUIRED

    rng = np.random.default_rng(0)
    N = 500
    arrays = {k: rng.normal(size=N) for k in REQUIRED if k not in ("slack", "h_substep_min")}
    arrays |= {"slack": np.zeros((N, 2)), "h": rng.normal(size=(N, 2)) * 1e-8, "rows_A": rng.normal(size=(N, 2, 3))}
    arrays["h_substep_min"] = arrays["h"] - 1e-9
    tr = Trajectory(arrays, {"dt_s": 0.001, "dtypes": {k: str(v.dtype) for k, v in arrays.items()},
                             "barriers": ["a", "b"], "hard": [True, True]})
    kept = read(tr.write(tmp_path / "kept.npz"))
    for k in ("h", "h_substep_min", "h_obs", "h_v"):
        assert kept[k].dtype == np.float32 and np.all(kept[k].astype(np.float64) <= tr[k]), k
        assert np.all(kept[k][tr[k] < 0] < 0), k  # every violation is still one
    assert "rows_A" in FILE_LEFT_OUT and "rows_A" not in kept.arrays and kept.meta["file"]["left_out"] == ["rows_A"]
    full = read(tr.write(tmp_path / "full.npz", full=True))
    assert all(np.array_equal(full[k], v) and full[k].dtype == v.dtype for k, v in arrays.items())


# ----------------------------------------------------------------------------------------------
# geometry


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_the_replays_kinematics_are_the_models_frames(name, rng):
    pytest.importorskip("adam", reason="adam is not installed (pip install 'cogsym[robots]')")
    robot = model_spec(name).robot
    geometry = UrdfGeometry(robot.urdf_path, robot.joints)
    lo, hi = np.array(robot.limits.lower), np.array(robot.limits.upper)
    q = rng.uniform(np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi), (4, robot.n))
    poses = geometry.frame_poses(q)
    assert set(robot.frames) <= set(poses)
    for frame in robot.frames:
        for k in range(len(q)):
            p, R = (np.array(v) for v in robot._frame(frame)(q[k]))
            assert np.max(np.abs(poses[frame][k, :3, 3] - p.ravel())) < FK_TOL, frame
            assert np.max(np.abs(poses[frame][k, :3, :3] - R)) < FK_TOL, frame
    assert np.allclose(np.linalg.norm(geometry.joint_axes(q)[1], axis=2), 1.0)
    assert all(len(link.mesh.faces) <= MAX_FACES for link in geometry.links)
    assert geometry.links[0].source.startswith("collision")  # what the control spheres cover


def test_the_planar_arms_points_are_the_models():
    spec = model_spec("planar_3link")
    robot, q_sym = spec.robot, cs.SX.sym("q", spec.robot.n)
    geometry = PlanarGeometry(robot.lengths)
    q = np.array([[0.3, -0.7, 1.1], [-1.2, 0.4, 0.2]])
    ee = cs.Function("ee", [q_sym], [robot.end_effector(q_sym)])
    mid = cs.Function("mid", [q_sym], [robot.link_point(q_sym, 1, 0.5)])
    for k in range(len(q)):
        want = planar_to_world(np.array(ee(q[k])).reshape(1, 2))[0]
        assert np.allclose(geometry.point("end_effector", (0, 0, 0), q)[k], want, atol=FK_TOL)
        want = planar_to_world(np.array(mid(q[k])).reshape(1, 2))[0]
        assert np.allclose(geometry.point("link1", (0.5 * robot.lengths[1], 0, 0), q)[k], want, atol=FK_TOL)
    assert np.allclose(geometry.joint_axes(q)[1], [0.0, -1.0, 0.0])  # the plane's normal, world -y


def test_stl_files_read_binary_and_ascii_alike(tmp_path):
    corners = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 1, 0], [0, 0, 1]]], float)
    binary = tmp_path / "b.stl"
    binary.write_bytes(b"\0" * 80 + struct.pack("<I", 2) + b"".join(
        struct.pack("<12fH", *([0.0] * 3), *tri.ravel(), 0) for tri in corners))
    text = tmp_path / "a.stl"
    text.write_text("solid t\n" + "".join("facet normal 0 0 0\nouter loop\n" + "".join(
        f"vertex {x} {y} {z}\n" for x, y, z in tri) + "endloop\nendfacet\n" for tri in corners) + "endsolid t\n")
    (va, fa), (vb, fb) = read_mesh(binary), read_mesh(text, (2.0, 2.0, 2.0))
    assert len(va) == 4 and len(fa) == 2  # the shared corners are merged
    assert np.array_equal(2 * va, vb) and np.array_equal(fa, fb)
    (tmp_path / "x.stl").write_text("not a mesh")
    with pytest.raises(ModelError, match="x.stl"):
        read_mesh(tmp_path / "x.stl")


def test_a_fine_mesh_is_thinned_to_the_budget():
    fine = sphere_mesh(0.1, rings=48, segments=96)
    assert len(fine.faces) > MAX_FACES
    thin = simplified(fine)
    assert 100 < len(thin.faces) <= MAX_FACES
    radius = np.linalg.norm(thin.vertices, axis=1)
    assert radius.max() <= 0.1 + 1e-12 and radius.min() > 0.08  # still the sphere
    small = Mesh(fine.vertices[:3], np.array([[0, 1, 2]]))
    assert simplified(small) is small


# ----------------------------------------------------------------------------------------------
# what a page holds


def test_the_frames_keep_each_hard_barriers_least_sample():
    t = np.arange(10_000) * 1e-3
    h = np.stack([np.sin(t), np.cos(3 * t), t - 3.3337], axis=1)
    h[4321, 0] = -1.0
    frames = frame_samples(t, h, [True, False, True])
    assert len(frames) <= MAX_FRAMES + 2 and frames[0] == 0 and frames[-1] == len(t) - 1
    assert 4321 in frames and int(np.argmin(h[:, 2])) in frames
    assert np.array_equal(frame_samples(t[:50], h[:50], [True] * 3), np.arange(50))


def test_a_planar_replay_holds_the_runs_points_and_every_samples_least_value(planar_run):
    tr = read(planar_run)
    data, notes = replay_data(tr)
    assert notes == [] and data["frames"] == data["samples"] == len(tr["t"])  # under MAX_FRAMES: every sample
    ee = next(s for s in data["spheres"] if s["name"] == "end effector")
    assert ee["barriers"] == ["obs0"] and ee["point"]
    assert np.max(np.abs(_f32(ee["position"]).reshape(-1, 3) - planar_to_world(tr["p"]))) < FLOAT32_TOL
    assert np.max(np.abs(_f32(data["path"]).reshape(-1, 3) - planar_to_world(tr["p"]))) < FLOAT32_TOL
    names = tr.meta["barriers"]
    for j, series in enumerate(data["plots"]["barriers"]):
        assert series["name"] == names[j]
        assert np.isclose(np.nanmin(_f32(series["min"])), np.min(tr["h"][:, j]), rtol=FLOAT32_TOL)
        assert np.isclose(np.nanmax(_f32(series["max"])), np.max(tr["h"][:, j]), rtol=FLOAT32_TOL)
    assert [link["name"] for link in data["links"]] == ["base", "link0", "link1"]


def test_a_run_written_before_trajectories_recorded_the_robot_is_drawn_from_its_model(planar_run, tmp_path):
    tr = read(planar_run)
    old = Trajectory(tr.arrays, {k: v for k, v in tr.meta.items()
                                 if k not in ("robot", "control_spheres", "barrier_kinds")})
    data, notes = replay_data(old)
    assert "declared again from the run's parameters" in notes[0]
    assert data["poses"] == replay_data(tr)[0]["poses"]
    unknown = Trajectory(tr.arrays, old.meta | {"model": "no_such_model"})
    data, notes = replay_data(unknown)
    assert data["links"] == [] and "could not be declared here" in notes[0] and "the arm is not drawn" in notes[0]
    replay = write_replay(unknown, tmp_path / "unknown.html")
    assert replay.size > 0 and "not drawn" in replay.path.read_text()


def test_cogsym_view_writes_one_html_file_and_refuses_another_name(planar_run, tmp_path, capsys):
    out = tmp_path / "replay.html"
    assert main(["view", str(planar_run), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    page = out.read_text()
    assert page.startswith("<!DOCTYPE html>") and page.count("<script") == 2  # the data, the script: inside
    assert re.search(r"<script[^>]+src=|<link|<img", page) is None
    for name in ("replay.html", "replay.js", "report.html", "sortable.js"):  # nothing that could ask the network
        assert re.search(r"https?://|fetch\(|XMLHttpRequest|import\(", template(name)) is None, name
    assert main(["view", str(planar_run), "--out", str(tmp_path / "replay.png")]) == 2
    assert "the name must end in .html" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "none.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# the campaign's page


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, build_dir):
    """A campaign of 8 runs of 1 s on the paper's arm (this process, no Dask) with its report: its
    directory and its declaration."""
    pytest.importorskip("pyarrow", reason="pyarrow is not installed (pip install 'cogsym[campaign]')")
    from cogsym.campaign.engine import run_campaign
    from cogsym.campaign.spec import campaign_from_dict

    out = tmp_path_factory.mktemp("campaign") / "tiny"
    spec = {"campaign": {"scenarios": ["disturbance"], "methods": ["proposed"], "tau_h_max": [0.5, 5.0],
                         "humans": ["sine", "worst-case"], "seeds": 2, "plant": {"masses_rel": 0.3}}}
    base = {"sim": {"T_total_s": 1.0}, "envelope": {"samples": 500, "refine_rounds": 1, "hold_states": 10}}
    declared = campaign_from_dict(spec, base, name="tiny")
    session = run_campaign(declared, out, workers=0, build_dir=build_dir, stream=io.StringIO())
    assert session.complete
    return out, declared


def test_the_campaign_page_links_the_replays_of_its_worst_runs_and_keeps_them(campaign, build_dir, tmp_path, capsys):
    import pyarrow.parquet as pq

    from cogsym.campaign.report import report_data
    from cogsym.campaign.report_html import REPLAYS, write_report_page
    from cogsym.campaign.layout import RUNS

    campaign, declared = campaign
    page = (campaign / "report.html").read_text()
    index = json.loads((campaign / "replays" / "index.json").read_text())
    summary = json.loads((campaign / "summary.json").read_text())
    worst = summary["worst"]["obs0"][0]["run"]
    assert len(index) == REPLAYS and str(worst) in index
    for run in index:
        assert f'href="replays/run{run}.html"' in page and (campaign / "replays" / f"run{run}.html").is_file()
    assert f"cogsym simulate --from-row {campaign}/{RUNS}:" in page and page.count('<table class="sortable">') >= 6
    assert "data:image/png;base64," in page and "report.html" in (campaign / "summary.md").read_text()
    stamp = (campaign / "replays" / f"run{worst}.html").stat().st_mtime_ns
    data = report_data(declared, pq.read_table(campaign / RUNS), campaign, [])
    write_report_page(declared, data, campaign, build_dir=build_dir)
    assert (campaign / "replays" / f"run{worst}.html").stat().st_mtime_ns == stamp  # the same build: kept
    other = next(r for r in range(len(data.rows)) if str(r) not in index)  # a run without a replay: the command
    assert main(["simulate", "--from-row", f"{campaign / RUNS}:{other}", "--build-dir", str(build_dir),
                 "--out", str(tmp_path / "again.npz"), "--view"]) == 0
    assert f"wrote {tmp_path / 'again.html'}" in capsys.readouterr().out and (tmp_path / "again.html").is_file()


# ----------------------------------------------------------------------------------------------
# in a browser


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium through playwright, or a skip that says what is missing."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
    if shutil.which(CHROMIUM) is None:
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium): the browser tests need Debian's chromium")
    with sync_api.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


class Page:
    """A page opened from a file, with every request and console error it made."""

    def __init__(self, browser, path: Path):
        self.page = browser.new_page(viewport={"width": 1400, "height": 860})
        self.requests, self.errors = [], []
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(path.resolve().as_uri(), wait_until="load")
        self.page.wait_for_function("() => document.body.dataset.ready === 'true'")

    def js(self, code: str, *args):
        return self.page.evaluate(code, *args)

    def offline(self) -> list[str]:
        """The requests to anywhere but a file or a data: URL (none expected)."""
        return [u for u in self.requests if not u.startswith(("file://", "data:"))]


def test_the_panda_replay_opens_offline_and_follows_its_slider(panda_run, browser):
    path = panda_run.with_suffix(".html")
    size = path.stat().st_size
    assert size < SIZE_BUDGET_BYTES, f"{path}: {size / 1e6:.2f} MB"
    view = Page(browser, path)
    assert view.offline() == [] and view.errors == []
    tr = read(panda_run)
    frames = view.js("() => cogsymReplay.frames")
    assert frames < len(tr["t"])  # a selection of the samples
    link = "panda_link6"
    before = view.js(f"() => [cogsymReplay.linkTransform('{link}'), cogsymReplay.cursorLeft(), cogsymReplay.renders()]")
    canvas = view.js("() => document.getElementById('scene').toDataURL()")
    target = int(0.8 * frames)
    view.page.locator("#slider").fill(str(target))  # what dragging the slider does: an input event
    view.page.wait_for_function(f"() => cogsymReplay.renders() > {before[2]}")
    frame, k, t, pose, left, cursor_t, want_left = view.js(
        f"() => [cogsymReplay.frame(), cogsymReplay.sample(), cogsymReplay.time(), cogsymReplay.linkTransform('{link}'), "
        "cogsymReplay.cursorLeft(), cogsymReplay.cursorTime(), cogsymReplay.timeToX(cogsymReplay.time())]")
    assert frame == target and t == pytest.approx(tr["t"][int(k)])
    robot = tr.meta["robot"]
    T = UrdfGeometry(robot["urdf"], robot["joints"]).frame_poses(tr["q"][int(k)])[link][0]
    assert np.max(np.abs(np.array(pose) - np.r_[T[:3, :3].ravel(), T[:3, 3]])) < FLOAT32_TOL
    assert np.max(np.abs(np.array(pose) - np.array(before[0]))) > 1e-3  # the link moved
    assert cursor_t == pytest.approx(t) and left == pytest.approx(want_left, abs=0.1) and left > before[1] + 100
    assert view.js("() => document.getElementById('scene').toDataURL()") != canvas
    assert view.errors == [] and view.offline() == []


def test_the_panda_replays_toggles_change_what_is_drawn_and_its_barriers_plot_by_kind(panda_run, browser):
    """The meshes are drawn under translucent control spheres by default; each toggle takes its part out of
    the scene (and only it) and puts it back; the barrier plot opens grouped by kind."""
    view = Page(browser, panda_run.with_suffix(".html"))
    drawn = view.js("() => cogsymReplay.drawn()")
    assert all(drawn[k] > 0 for k in ("meshes", "spheres", "path", "obstacles")), drawn
    assert view.page.locator("#barrier-view").input_value() == "kind"
    kinds = view.js("() => cogsymReplay.barrierKinds()")
    assert kinds[0] == "obstacles (2)" and "joint limits (7)" in kinds and "speed" in kinds
    for part in ("spheres", "meshes", "path", "obstacles"):
        canvas = view.js("() => document.getElementById('scene').toDataURL()")
        renders = view.js("() => cogsymReplay.renders()")
        view.page.click(f"#show-{part}")
        view.page.wait_for_function(f"() => cogsymReplay.renders() > {renders}")
        off = view.js("() => cogsymReplay.drawn()")
        assert off[part] == 0 and all(off[k] == drawn[k] for k in drawn if k != part), (part, off)
        assert view.js("() => document.getElementById('scene').toDataURL()") != canvas, part
        renders = view.js("() => cogsymReplay.renders()")
        view.page.click(f"#show-{part}")
        view.page.wait_for_function(f"() => cogsymReplay.renders() > {renders}")
        assert view.js("() => cogsymReplay.drawn()") == drawn
    assert view.errors == []


def test_the_planar_replay_plays_and_its_cursor_follows(planar_run, browser, tmp_path):
    replay = write_replay(read(planar_run), tmp_path / "planar.html")
    view = Page(browser, replay.path)
    assert view.errors == [] and view.offline() == []
    view.page.click("#play")
    view.page.wait_for_function("() => cogsymReplay.frame() > 20")
    frame, t, cursor_t = view.js("() => [cogsymReplay.frame(), cogsymReplay.time(), cogsymReplay.cursorTime()]")
    assert cursor_t == t
    view.page.click("#play")  # pause
    assert view.js("() => cogsymReplay.playing()") is False
    view.page.select_option("#jump", index=1)  # the least sample of the first hard barrier
    h = read(planar_run)["h"][:, 0]
    assert view.js("() => cogsymReplay.sample()") == int(np.argmin(h))
    assert view.errors == []


def test_the_campaign_page_sorts_its_tables_and_opens_a_replay(campaign, browser):
    view = Page(browser, campaign[0] / "report.html")
    assert view.errors == [] and view.offline() == []
    table = view.page.locator("h3:has-text('min h_obs0') + table").first  # the worst runs of obs0
    heads = table.locator("thead th")
    texts = [heads.nth(i).inner_text() for i in range(heads.count())]
    col = texts.index("min h")

    def column() -> list[float]:
        return [float(v) for v in table.locator(f"tbody tr td:nth-child({col + 1})").evaluate_all(
            "cells => cells.map(c => c.dataset.v)")]

    heads.nth(col).click()
    assert column() == sorted(column())
    heads.nth(col).click()
    assert column() == sorted(column(), reverse=True)
    link = view.page.locator("a[href^='replays/']").first
    with view.page.expect_navigation():
        link.click()
    view.page.wait_for_function("() => document.body.dataset.ready === 'true' && !!window.cogsymReplay")
    assert view.js("() => cogsymReplay.frames") > 0
    assert view.errors == [] and view.offline() == []
