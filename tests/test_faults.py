"""Fault injection: broken builds, interrupted runs, bad input, diverging runs.

Each test does what a user's machine or a user does by accident and holds cogsym to
its promise: a damaged build is detected and rebuilt, never loaded; a result file is
whole under its final name or absent; a controller never returns a non-finite torque;
a bad value or a diverging run gets a message that names its cause.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cogsym import cli
from cogsym.status import Status
from cogsym.compile.builds import (
    BuildError,
    check_build,
    ensure_build,
    load_module,
    outcome,
)
from cogsym.compile.runtime import load
from cogsym.control.base import StepInputs
from cogsym.control.cbf_qp import CbfQpController
from cogsym.control.fast import FastStep
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.errors import ControlError, ControlInputError, ParameterError
from cogsym.files import atomic_open, digest_tree
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.sim.trajectory import read
from cogsym.study.paper import run_study
from cogsym.symbolic.model import build_model


def _sigint_as_a_terminal_sends_it() -> None:
    """SIGINT's default disposition, in a child before it runs (``preexec_fn``): a shell starts
    background jobs (``cmd &`` without job control, ``nohup``) with SIGINT ignored, which Python
    then keeps, and the child would not see the test's Ctrl-C at all."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def sigint_raises():
    """This process turns SIGINT into KeyboardInterrupt, whatever it inherited (see above)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


ROOT = Path(__file__).resolve().parent.parent
#: a short study: every phase of `cogsym run` (runs, tables, figures, claims) in a few seconds
#: a short study with a small envelope search (the envelope is not what these tests are about)
SHORT_TOML = ('[sim]\nT_total_s = 1.0\n[scenario]\ndisturbance_windows_s = [[0.3, 0.6]]\nfault_start_s = 0.5\n'
              '[envelope]\nsamples = 500\nrefine_rounds = 1\nhold_states = 10\n')


@pytest.fixture(scope="module")
def paper():
    return build_model(paper_2link())


def _extension(build_path: Path) -> Path:
    return next(build_path.glob("_cogsym_*.so"))


def _fresh_build(paper, directory: Path):
    info = ensure_build(paper, directory)
    assert not info.reused and info.repaired is None
    return info


# ---------------------------------------------------------------------------- builds
@pytest.mark.parametrize("keep_bytes", [0, 50_000])
def test_truncated_extension_is_corrupt_then_rebuilt_and_loads(paper, tmp_path, keep_bytes):
    info = _fresh_build(paper, tmp_path)
    lib = _extension(info.path)
    with lib.open("r+b") as fh:  # truncate in place, as a full disk or a killed copy does
        fh.truncate(keep_bytes)
    status, _ = check_build(paper, tmp_path)
    assert status.state == "corrupt" and lib.name in status.reason
    with pytest.raises(BuildError, match="CORRUPT"):
        load_module(info)  # never dlopen'ed unverified (a 50 KB stub died with SIGBUS)
    again = ensure_build(paper, tmp_path)
    assert not again.reused and "sha256 differs" in again.repaired
    assert "was corrupt" in outcome(again) and "rebuilt" in outcome(again)
    assert check_build(paper, tmp_path)[0].ok
    out = load(paper, build_dir=tmp_path)["rows"](x=[0.3, 0.5, 0.1, -0.2, 0.8, 0.7], alpha=0.4, c_task=0.0,
                                                  f_int=0.0, tau_h_max=1.0)
    ref = load(paper, backend="casadi")["rows"](x=[0.3, 0.5, 0.1, -0.2, 0.8, 0.7], alpha=0.4, c_task=0.0,
                                                f_int=0.0, tau_h_max=1.0)
    np.testing.assert_allclose(out["b"], ref["b"], rtol=1e-12)


def test_deleted_extension_is_rebuilt_and_compiled_means_installed(paper, tmp_path):
    info = _fresh_build(paper, tmp_path)
    _extension(info.path).unlink()
    assert check_build(paper, tmp_path)[0].describe().startswith("CORRUPT")
    again = ensure_build(paper, tmp_path)
    assert "is missing" in again.repaired
    assert again.library.is_file() and check_build(paper, tmp_path)[0].ok


@pytest.mark.parametrize("damage", ["garbage in the CasADi C", "record deleted", "record edited"])
def test_damaged_sources_or_record_are_corrupt(paper, tmp_path, damage):
    info = _fresh_build(paper, tmp_path)
    if damage == "garbage in the CasADi C":
        c = info.path / "paper_2link.c"
        c.write_text(c.read_text() + "\nthis is not C\n")
    elif damage == "record deleted":
        (info.path / "build.json").unlink()
    else:
        rec = json.loads((info.path / "build.json").read_text())
        rec["files"]["paper_2link_step.c"] = "0" * 64
        (info.path / "build.json").write_text(json.dumps(rec))
    status, _ = check_build(paper, tmp_path)
    assert status.state == "corrupt", damage
    again = ensure_build(paper, tmp_path)
    assert again.repaired and check_build(paper, tmp_path)[0].ok
    assert (info.path / "paper_2link.c").read_text() == again.source.files["paper_2link.c"]


def test_build_dir_that_cannot_be_written_names_it_and_the_ways_out(paper, tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    with pytest.raises(BuildError) as err:
        ensure_build(paper, blocker / "generated")
    msg = str(err.value)
    assert str(blocker) in msg and "--build-dir" in msg and "--backend casadi" in msg
    # A read-only directory: root (as CI runs) may write anywhere, so the denial is injected
    # where the build creates its temporary directory, which is what failed for a user.
    import cogsym.files as files

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(files.tempfile, "mkdtemp", denied)
    with pytest.raises(BuildError) as err:
        ensure_build(paper, tmp_path / "ro")
    assert "Permission denied" in str(err.value) and "--backend casadi" in str(err.value)


#: run as root (as CI does), the build runs without the capabilities that let root write anywhere
#: (setpriv, util-linux), so that the chmod 555 directory denies it as it does a user
UNPRIVILEGED = ["setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner"] if os.geteuid() == 0 else []


def test_read_only_build_dir_is_a_clear_error(tmp_path):
    if UNPRIVILEGED and shutil.which(UNPRIVILEGED[0]) is None:
        pytest.skip("running as root without setpriv (util-linux): no way to drop root's write permission")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    code = ("from cogsym.compile.builds import ensure_build; from cogsym.errors import BuildError; "
            "from cogsym.symbolic.model import build_model; from cogsym.declare.registry import paper_2link\n"
            f"try:\n    ensure_build(build_model(paper_2link()), {str(ro)!r})\n"
            "except BuildError as exc:\n    print('BuildError:', exc)")
    try:
        res = subprocess.run([*UNPRIVILEGED, sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    finally:
        ro.chmod(0o755)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("BuildError:") and "--backend casadi" in res.stdout, res.stdout + res.stderr
    assert list(ro.iterdir()) == [], "nothing was written"


def test_build_killed_mid_compile_leaves_nothing_the_next_build_keeps(tmp_path):
    code = ("from cogsym.compile.builds import ensure_build; from cogsym.symbolic.model import build_model; "
            "from cogsym.declare.registry import paper_2link; "
            f"ensure_build(build_model(paper_2link()), {str(tmp_path)!r})")
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(tmp_path.glob(".paper_2link-*/*_step.c")):
        assert proc.poll() is None, f"the build ended before it could be killed: {proc.stderr.read()}"
        time.sleep(0.01)
    time.sleep(0.2)  # cc is running now (writing the sources takes milliseconds)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole job, compiler included, as Ctrl-\ or an OOM kill does
    proc.wait()
    left = list(tmp_path.glob(".paper_2link-*"))
    assert left, "the kill must land during the compile for this test to test anything"
    assert not list(tmp_path.glob("paper_2link-*")), "nothing under a final name"
    model = build_model(paper_2link())
    info = ensure_build(model, tmp_path)
    assert not info.reused and check_build(model, tmp_path)[0].ok
    left = [p for p in tmp_path.glob(".*") if p.is_dir()]  # (the build's lock file stays, by design)
    assert not left, f"the dead build's temporary directory was removed: {left}"


def test_concurrent_repairs_compile_once_and_never_remove_a_good_build(paper, tmp_path):
    info = _fresh_build(paper, tmp_path)
    _extension(info.path).write_bytes(b"")  # corrupt: both processes below find it so
    code = ("import sys; from cogsym.compile.builds import ensure_build, outcome; "
            "from cogsym.symbolic.model import build_model; from cogsym.declare.registry import paper_2link; "
            f"print(outcome(ensure_build(build_model(paper_2link()), {str(tmp_path)!r})))")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    said = sorted(o.strip().splitlines()[-1] for o, _ in outs)
    assert said[0].startswith("reused") and said[1].startswith("was corrupt"), said  # one compiles, one reuses
    assert check_build(paper, tmp_path)[0].ok


def test_build_py_check_without_a_compiler_says_so(tmp_path):
    """No cc on PATH: --check cannot name the builds (a build's hash holds its compiler), so it says
    that, not "MISSING or STALE" under another hash."""
    empty = tmp_path / "bin"
    empty.mkdir()
    res = subprocess.run([sys.executable, str(ROOT / "build.py"), "--check", "--build-dir", str(tmp_path),
                          "--model", "paper_2link"], capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, PATH=str(empty)))
    assert res.returncode == 2 and "MISSING" not in res.stdout, res.stdout + res.stderr
    assert "--check names each build by this machine's C compiler, and there is none: no C compiler found" in res.stderr


def test_build_py_check_says_corrupt_and_cogsym_rows_rebuilds_saying_so(tmp_path):
    env = dict(os.environ)
    build = [sys.executable, str(ROOT / "build.py"), "--build-dir", str(tmp_path), "--model", "paper_2link"]
    subprocess.run(build, check=True, capture_output=True, text=True, cwd=ROOT)
    lib = next(tmp_path.glob("paper_2link-*/_cogsym_*.so"))
    with lib.open("r+b") as fh:
        fh.truncate(50_000)
    check = subprocess.run([*build, "--check"], capture_output=True, text=True, cwd=ROOT, env=env)
    assert check.returncode == 1 and "CORRUPT" in check.stdout, check.stdout + check.stderr
    rows = subprocess.run([sys.executable, "-m", "cogsym.cli", "rows", "--build-dir", str(tmp_path)],
                          capture_output=True, text=True, cwd=ROOT)
    assert rows.returncode == 0, rows.stderr
    assert "was corrupt" in rows.stdout and "rebuilt" in rows.stdout and "obs0" in rows.stdout
    assert subprocess.run([*build, "--check"], capture_output=True, text=True, cwd=ROOT).returncode == 0


# ---------------------------------------------------------------------------- results
def _study_state(out: Path) -> dict[str, str]:
    return digest_tree(out) if out.exists() else {}


def _assert_whole(out: Path, foreign: tuple[str, ...] = ()) -> None:
    """Every file under its final name is whole; summary.json vouches for exactly the study's
    files (``foreign``: another command's files, which the study leaves alone)."""
    assert not list(out.parent.glob(f".{out.name}.staging-*")), "a staging directory was left behind"
    assert not [p for p in out.rglob(".*")], "a temporary file was left under the results"
    for f in out.rglob("*.npz"):
        read(f)  # raises on a damaged or incomplete trajectory
    for f in out.rglob("*.png"):
        data = f.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[-8:-4] == b"IEND", f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["files"] == digest_tree(out, exclude=("summary.json", *foreign))


@pytest.fixture(scope="module")
def old_study(tmp_path_factory, build_dir):
    """A finished short study (seed 1) beside another command's file, and its config."""
    root = tmp_path_factory.mktemp("old_study")
    cfg = root / "short.toml"
    cfg.write_text(SHORT_TOML)
    out = root / "results"
    run_study(Params.from_toml(cfg), out, build_dir=build_dir, seed=1, show_progress=False)
    (out / "compare.md").write_text("another command's file: kept\n")
    return out, cfg


def _run_paused(out: Path, cfg: Path, build_dir, phase: str, flag: Path, seed: int = 0, **popen):
    """``cogsym run`` into ``out``, paused at ``phase`` (cogsym.interrupts.pause_point): the child once
    it waits there."""
    env = os.environ | {"COGSYM_PAUSE_AT": phase, "COGSYM_PAUSE_FILE": str(flag)}
    cmd = [sys.executable, "-m", "cogsym.cli", "run", "--seed", str(seed), "--config", str(cfg), "--out", str(out),
           "--build-dir", str(build_dir)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            **popen)
    deadline = time.monotonic() + 120
    while proc.poll() is None and not flag.exists() and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, f"cogsym run ended before it reached {phase}: {proc.stderr.read()}"
    return proc


#: every phase of cogsym run, each stopped by SIGTERM; and SIGHUP and Ctrl-C at one phase each
RUN_PHASES = ("build", "envelope", "simulate", "figures", "staged", "install")
SIGNAL_CASES = [(p, signal.SIGTERM) for p in RUN_PHASES] + [("simulate", signal.SIGHUP), ("install", signal.SIGINT)]


@pytest.mark.parametrize("phase, sig", SIGNAL_CASES, ids=[f"{p}-{s.name}" for p, s in SIGNAL_CASES])
def test_a_signal_at_each_phase_of_cogsym_run_leaves_the_old_results_or_the_new(tmp_path, build_dir, old_study,
                                                                               phase, sig):
    """SIGTERM, SIGHUP or Ctrl-C while ``cogsym run`` waits at a phase: before the install, the old
    results stay exactly as they were; during the install (its renames hold the signal), the new
    results are complete. Either way the exit code is 128 + the signal, the message says where the
    results are, no staging directory is left and another command's file survives."""
    pristine, cfg = old_study
    out = tmp_path / "results"
    shutil.copytree(pristine, out)
    before = _study_state(out)
    proc = _run_paused(out, cfg, build_dir, phase, tmp_path / "paused", preexec_fn=_sigint_as_a_terminal_sends_it)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig and "only when complete" in err, err
    _assert_whole(out, foreign=("compare.md",))
    seed = json.loads((out / "summary.json").read_text())["seed"]
    if phase == "install":
        assert seed == 0, "a signal during the install waits for it: the new results are complete"
    else:
        assert seed == 1 and _study_state(out) == before, f"stopped at {phase}: the old results changed"


def test_a_run_killed_while_installing_is_cleaned_up_by_the_next(tmp_path, build_dir, old_study):
    """SIGKILL (nothing can hold it) halfway through the install, after the old results of another
    configuration (other file names): the directory is not a complete run (no summary.json),
    and the next run leaves only its own files, none of the old run's."""
    pristine, cfg = old_study
    out = tmp_path / "results"
    shutil.copytree(pristine, out)
    other = tmp_path / "other.toml"
    other.write_text(SHORT_TOML + "[safety]\ntau_h_max_Nm = 1.5\n")  # other run labels, other file names
    proc = _run_paused(out, other, build_dir, "install", tmp_path / "paused")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert not (out / "summary.json").exists() and (out / ".summary.json.installing").is_file()
    old_runs = {p.name for p in (pristine / "runs").iterdir()}
    assert old_runs & {p.name for p in (out / "runs").iterdir()}, "the old run's files must still be there to clean"
    done = subprocess.run([sys.executable, "-m", "cogsym.cli", "run", "--config", str(other), "--out", str(out),
                           "--build-dir", str(build_dir)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    new = set(json.loads((out / "summary.json").read_text())["files"])
    stale = [f for f in sorted(old_runs) if f"runs/{f}" not in new and (out / "runs" / f).exists()]
    assert not stale, f"the old run's files were left beside the new ones: {stale}"
    _assert_whole(out, foreign=("compare.md",))


def _staged_run(tmp_path, paper_model):
    import cogsym.files as files

    with files.staged_output(tmp_path / "results", "summary.json") as stage:
        (stage.path / "table.md").write_text("never installed\n")


def _build(tmp_path, paper_model):
    load(paper_model, build_dir=tmp_path)


def _export(tmp_path, paper_model):
    from cogsym.codegen.export import export

    export(paper_model, tmp_path / "exported")


#: every user of files.owned_workdir: what it makes, and the directories it must not leave
WORKDIR_USERS = {"staged output": (_staged_run, ".results.staging-*"), "build": (_build, ".paper_2link-*"),
                 "export": (_export, ".exported.export-*")}


@pytest.mark.parametrize("user", WORKDIR_USERS)
@pytest.mark.parametrize("threads", [1, 2])
def test_ctrl_c_the_moment_the_workdir_exists_leaves_none(tmp_path, monkeypatch, sigint_raises, threads, user,
                                                          paper_model):
    """A real SIGINT right after a work directory's mkdir (a run's stage, a build's, an export's),
    before the block that removes it is entered: held back while it is made, it lands inside that
    block, which removes it. With a second thread running (as a campaign's Dask client has; numpy's
    BLAS thread is always there), the process-directed signal may go to that thread: holding it
    must not depend on which thread receives it."""
    import threading

    import cogsym.files as files

    make, leftovers = WORKDIR_USERS[user]
    done = threading.Event()
    if threads == 2:
        threading.Thread(target=done.wait, daemon=True).start()
    real = files.owned_tempdir

    def made_then_interrupted(parent, prefix):
        path = real(parent, prefix)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)  # time for another thread to take the signal while this one is still here
        return path

    monkeypatch.setattr(files, "owned_tempdir", made_then_interrupted)
    try:
        with pytest.raises(KeyboardInterrupt):
            make(tmp_path, paper_model)
    finally:
        done.set()
    left = [p for p in tmp_path.glob(leftovers) if p.is_dir()]  # a build's lock file stays, by design
    assert not left, f"the {user}'s work directory was left behind: {left}"
    assert not (tmp_path / "results").exists() and not (tmp_path / "exported").exists()


def test_ctrl_c_while_a_figure_is_drawn_comes_after_the_draw(tmp_path, sigint_raises):
    """A SIGINT while a figure is drawn is held until the draw ends and then raised as
    KeyboardInterrupt (not left to matplotlib's compiled code, which once turned it into a
    TypeError); the part-written file is removed. The first artist sends the signal, and the one
    drawn after it must still be drawn (unheld, the interrupt stops the draw at the first)."""
    from matplotlib.artist import Artist

    from cogsym.study.figures import save_figure, subplots

    drawn, armed = [], []

    class Marker(Artist):
        def __init__(self, name, interrupt):
            super().__init__()
            self.name, self.interrupt = name, interrupt

        def draw(self, renderer):
            if self.interrupt and armed:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # a signal not held is raised here, before the next artist
            if armed:
                drawn.append(self.name)

    fig, ax = subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1])
    fig.add_artist(Marker("first", True))
    fig.add_artist(Marker("second", False))
    layout = fig.tight_layout  # which draws the figure too: the signal is sent in savefig's draw only

    def layout_then_arm():
        layout()
        armed.append(True)

    fig.tight_layout = layout_then_arm
    with pytest.raises(KeyboardInterrupt):
        save_figure(fig, tmp_path / "fig.png")
    # savefig may draw more than once (its layout pass): every draw it made ran to its end
    assert drawn and drawn == ["first", "second"] * (len(drawn) // 2), drawn
    assert list(tmp_path.iterdir()) == [], "the part-written figure was left"


def test_interrupt_while_installing_leaves_no_summary(tmp_path, build_dir, monkeypatch):
    """The install window (files moved one by one): summary.json goes first and comes back last."""
    import cogsym.files as files

    params = Params.from_dict({"sim": {"T_total_s": 0.3}})
    out = tmp_path / "results"
    run_study(params, out, build_dir=build_dir, seed=1, show_progress=False)
    real, calls = os.replace, {"n": 0}

    def flaky(src, dst):
        if Path(dst).parent in (out, out / "runs", out / "figures"):  # a move into the results: installing
            calls["n"] += 1
            if calls["n"] == 5:
                raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(files.os, "replace", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_study(params, out, build_dir=build_dir, seed=0, show_progress=False)
    assert calls["n"] == 5, "the interrupt must land while installing"
    assert not (out / "summary.json").exists(), "a half-installed study must not carry the completeness marker"
    assert not list(tmp_path.glob(".results.staging-*"))


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "table.md"
    target.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as fh:
            fh.write("half of the new")
            raise RuntimeError("disk full")
    assert target.read_text() == "old\n" and list(tmp_path.iterdir()) == [target]


def test_read_rejects_incomplete_and_damaged_trajectories(tmp_path, build_dir):
    loaded = load(paper_2link(), build_dir=build_dir)
    tr = simulate(loaded, Params.from_dict({"sim": {"T_total_s": 0.2}}), RunSpec())
    path = tr.write(tmp_path / "run.npz")
    with np.load(path) as data:
        kept = {k: data[k] for k in data.files if k not in ("h_obs", "slack", "qp_status")}
    np.savez_compressed(tmp_path / "cut.npz", **kept)
    with pytest.raises(ParameterError, match="missing array.*h_obs.*slack.*qp_status"):
        read(tmp_path / "cut.npz")
    data = path.read_bytes()
    (tmp_path / "short.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ParameterError, match="damaged"):
        read(tmp_path / "short.npz")
    csv = tr.write(tmp_path / "run.csv")
    text = csv.read_text()
    csv.write_text(text[: len(text) // 2])
    with pytest.raises(ParameterError, match="damaged"):
        read(csv)


# ---------------------------------------------------------------------------- controller inputs and outputs
@pytest.fixture(scope="module")
def steps(build_dir):
    loaded = load(paper_2link(), build_dir=build_dir)
    p = Params()
    return loaded, FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s), CbfQpController(loaded, p, tau_h_max=1.0)


X = np.array([0.3, 0.5, 0.4, -0.2, 0.8, 0.7])
BAD_INPUTS = [  # (what, x, alpha, the field the error must name)
    ("alpha = 1", X, 1.0, "alpha"), ("alpha = -0.1", X, -0.1, "alpha"), ("alpha = 2", X, 2.0, "alpha"),
    ("alpha = 0.999999", X, 0.999999, "alpha"), ("A = 2", np.r_[X[:4], 2.0, 0.7], 0.4, "A ="),
    ("T = -1", np.r_[X[:5], -1.0], 0.4, "T ="), ("x nan", np.r_[np.nan, X[1:]], 0.4, "x ="),
]


@pytest.mark.parametrize("what,x,alpha,field", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_controller_inputs_are_named_errors_and_flagged_finite_in_c(steps, what, x, alpha, field):
    loaded, fast, ref = steps
    args = (x, alpha, 0.0, 0.0, False, X[:2], np.zeros(2), np.zeros(2))
    for ctrl in (fast, ref):
        with pytest.raises(ControlInputError, match=field):
            ctrl.step(StepInputs(*args))
    fast.set(StepInputs(*args))
    code = fast()  # the C call itself: a status bit and a finite, documented output
    u = fast.outputs["u"]
    assert code & Status.FALLBACK and np.all(np.isfinite(u)), what
    if np.all(np.isfinite(x)):
        assert code & Status.INPUT_OUT_OF_RANGE
        eps = Params().authority.eps
        clamped = min(1 - eps, max(eps, alpha))
        xc = np.r_[x[:4], np.clip(x[4:], 0, 1)]
        brake = loaded["nominal"](x=xc, alpha=clamped, q_d=xc[:2], qd_d=np.zeros(2), qdd_d=np.zeros(2))["tau_r_nom"]
        np.testing.assert_allclose(u[:2], brake, rtol=1e-12)  # the documented brake at the clamped inputs
    else:
        assert code & Status.NONFINITE_INPUT and np.all(u == 0.0)


@pytest.mark.parametrize("alpha", [0.15, 0.85])  # eps and 1 - eps: the ends of the domain
@pytest.mark.parametrize("tau_r_max", [np.inf, 50.0])
def test_huge_velocity_never_gives_a_non_finite_torque(build_dir, alpha, tau_r_max):
    p = Params().override(control={"tau_r_max_Nm": tau_r_max})
    loaded = load(paper_2link(p), build_dir=build_dir)
    x = np.array([0.3, 0.5, 1e160, -1e160, 0.8, 0.7])
    args = (x, alpha, 0.0, 0.0, False, X[:2], np.zeros(2), np.zeros(2))
    inp = StepInputs(*args)
    for rep in (FastStep(loaded, tau_h_max=1.0, dt=0.01).step(inp), CbfQpController(loaded, p, tau_h_max=1.0).step(inp)):
        assert rep.fallback and np.all(np.isfinite(rep.u)), rep.status
        assert np.all(np.abs(rep.u[:2]) <= tau_r_max)


def test_fallback_brake_is_never_infinite_at_the_domain_edge(steps):
    loaded, fast, ref = steps
    eps = Params().authority.eps
    for alpha in (eps, 1 - eps):
        for ctrl in (fast, ref):
            rep = ctrl.step(StepInputs(X, alpha, 0.0, 0.0, False, X[:2], np.zeros(2), np.zeros(2)))
            assert np.all(np.isfinite(rep.u)) and not rep.fallback


# ---------------------------------------------------------------------------- messages
@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_divergence_names_the_step_and_the_likely_cause(build_dir, loop):
    # the paper's rows alone: with the sampled-data margin the loop does not diverge at 50 N m
    # (it violates the velocity bound instead, which tests/test_worst_case.py reports)
    p = Params.from_dict({"sim": {"T_total_s": 3.0}, "safety": {"sampled_data_margin": False}})
    loaded = load(paper_2link(p), build_dir=build_dir)
    with pytest.raises(ControlError) as err:
        simulate(loaded, p, RunSpec(tau_h_max=50.0), loop=loop)
    msg = str(err.value)
    assert "non-finite during step" in msg and "t = " in msg and f"{loop} loop" in msg
    assert "human-torque bound 50 N m" in msg and "control.tau_r_max_Nm" in msg


@pytest.mark.parametrize("section,key,value,words", [
    ("control", "Kp", float("inf"), "finite"),
    ("sim", "dt_s", 0.3, "unstable"),
    ("sim", "T_total_s", 0.005, "at least one sample"),
    ("safety", "v_max_rad_s", 1e300, "rad/s"),
    ("safety", "tau_h_max_Nm", 1e308, "N m"),
])
def test_insane_values_are_rejected_naming_the_field(section, key, value, words):
    with pytest.raises(ParameterError) as err:
        Params.from_dict({section: {key: value}})
    assert f"{section}.{key}" in str(err.value) and words in str(err.value)


def test_run_spec_checks_seed_and_human_bound():
    with pytest.raises(ParameterError, match="--seed"):
        RunSpec(seed=-5)
    with pytest.raises(ParameterError, match="--tau-h-max"):
        RunSpec(tau_h_max=1e308)


def test_cli_checks_integers_and_out_before_building_or_writing(tmp_path, capsys):
    out = tmp_path / "res"
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--seed", "-5", "--out", str(out), "--build-dir", str(tmp_path / "gen")])
    assert exc.value.code == 2 and "--seed" in capsys.readouterr().err
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert cli.main(["simulate", "--out", str(blocker / "x.npz"), "--build-dir", str(tmp_path / "gen")]) == 2
    assert "cannot be written" in capsys.readouterr().err
    assert cli.main(["run", "--out", str(blocker / "r"), "--build-dir", str(tmp_path / "gen")]) == 2
    assert not out.exists() and not (tmp_path / "gen").exists(), "nothing was built or made"


# the half-written ZipFile's own __del__ then fails to close a closed file: numpy's object, not ours
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_an_interrupt_inside_the_npz_writer_stays_an_interrupt(tmp_path, monkeypatch):
    """numpy's zip cleanup turns a Ctrl-C inside savez into a ValueError ("Can't close the ZIP
    file while there is an open writing handle"), which made `cogsym run` exit 1 with a traceback
    instead of 130 (seen once in CI); the write gives the interrupt back and leaves no file."""
    import zipfile

    from cogsym.sim.trajectory import REQUIRED, Trajectory

    tr = Trajectory({k: np.zeros(3) for k in REQUIRED}, {"dtypes": {}})
    real = zipfile.ZipFile.open

    def interrupted(self, name, *args, **kwargs):
        handle = real(self, name, *args, **kwargs)
        if str(name).startswith("h_"):
            raise KeyboardInterrupt
        return handle

    monkeypatch.setattr(zipfile.ZipFile, "open", interrupted)
    with pytest.raises(KeyboardInterrupt):
        tr.write(tmp_path / "run.npz")
    assert list(tmp_path.iterdir()) == []


def test_a_ctrl_c_inside_an_extension_import_is_an_interrupt(monkeypatch, capsys):
    """A SIGINT that lands while a C extension initialises (matplotlib's Agg backend, say) surfaces as
    ImportError("initialization failed") raised from the KeyboardInterrupt: still exit 130."""
    from cogsym import cli

    def interrupted_import(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc

    def broken_import(args):
        raise ImportError("no module named nothing")

    monkeypatch.setattr(cli, "_cmd_rows", interrupted_import)
    assert cli.main(["rows"]) == 130
    assert "interrupted" in capsys.readouterr().err
    monkeypatch.setattr(cli, "_cmd_rows", broken_import)
    with pytest.raises(ImportError, match="no module named nothing"):
        cli.main(["rows"])


def test_a_run_that_violates_only_the_speed_barrier_says_so_in_its_summary(tmp_path, build_dir, capsys):
    """No CBF and a low speed bound: h_v goes below zero, the obstacle holds. The first safety count
    is ``hard_violations`` (every hard barrier), not the obstacle's alone; the verdict that ends the
    summary names h_v; --strict exits 1; and a campaign row of the run counts its violating samples."""
    pytest.importorskip("pyarrow", reason="pyarrow is not installed (pip install 'cogsym[campaign]')")
    from cogsym.campaign.runner import outcomes

    cfg = tmp_path / "slow.toml"
    cfg.write_text("[sim]\nT_total_s = 1.0\n[safety]\nv_max_rad_s = 0.5\n")
    run = tmp_path / "run.npz"
    assert cli.main(["simulate", "--method", "no-cbf", "--config", str(cfg), "--out", str(run), "--no-envelope",
                     "--build-dir", str(build_dir)]) == 0
    out = capsys.readouterr().out
    counts = [ln.split() for ln in out.splitlines() if ln.startswith("  ")]
    assert counts[0][0] == "hard_violations" and int(counts[0][1]) > 0, out
    assert ["obstacle_violations", "0"] in counts, out
    assert [ln for ln in out.splitlines() if not ln.startswith("build ")][0].startswith("verdict: nothing is guaranteed")
    status = out.strip().splitlines()[-1]
    assert status.startswith("verdict: HARD BARRIER VIOLATED: 1 of 4 went below zero: v (min -"), status
    assert status.endswith("; held: obs0, obs0_l0_100, obs0_l1_50"), status
    assert cli.main(["simulate", "--method", "no-cbf", "--config", str(cfg), "--out", str(run), "--no-envelope",
                     "--build-dir", str(build_dir), "--strict"]) == 1
    row = outcomes(read(run))
    assert row["violating_samples"] > 0 and row["min_h_v"] < 0 <= row["min_h_obs0"]


@pytest.mark.parametrize("speed", [100.0, 1e4])
def test_the_plain_call_never_hands_back_an_unguarded_input_unannounced(steps, speed):
    """At an extreme joint speed the step relaxes a hard row or leaves a margin unmet (a torque of
    1e3 to 1e7 N m, no torque bound being set): the strict plain call raises, holding the input and
    the status; a step made with strict=False returns the same input and flags it in .status."""
    from cogsym.control.fast import UNGUARDED
    from cogsym.errors import UnguardedInputError

    loaded, fast, _ = steps
    x = np.array([0.3, 0.5, speed, -speed, 0.8, 0.7])
    args = (x, 0.4, 0.0, 0.0, False, x[:2].copy(), np.zeros(2), np.zeros(2))
    with pytest.raises(UnguardedInputError, match="carries no guarantee") as exc:
        fast.u(*args)
    assert exc.value.status & UNGUARDED and np.max(np.abs(exc.value.u)) > 1e3
    lax = FastStep(loaded, tau_h_max=1.0, strict=False)
    np.testing.assert_array_equal(lax.u(*args), exc.value.u)
    assert lax.status == exc.value.status


@pytest.mark.parametrize("command, nth", [("simulate", 1), ("run", 3)])
def test_a_full_disk_is_one_clear_line_and_the_old_results_stay(tmp_path, build_dir, old_study, monkeypatch, capsys,
                                                                command, nth):
    """ENOSPC while a result file is written (at its fsync): exit 3 (not 2, bad input), one line
    naming the file and the free space, no temporary file left, the previous results untouched."""
    import errno

    import cogsym.files as files

    pristine, cfg = old_study
    out = tmp_path / ("results" if command == "run" else "run.npz")
    if command == "run":
        shutil.copytree(pristine, out)
    before = _study_state(out) if command == "run" else None
    real, calls = files.os.fsync, []

    def full(fd):
        calls.append(fd)
        if len(calls) == nth:  # simulate writes one file, run many: a write inside its stage
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(files.os, "fsync", full)
    extra = ["--no-envelope"] if command == "simulate" else ["--seed", "0"]
    code = cli.main([command, "--config", str(cfg), "--out", str(out), "--build-dir", str(build_dir), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(calls) == nth, err
    assert err[-1].startswith("cogsym: error: disk full: writing ") and "free there" in err[-1], err
    assert "run the same command again" in err[-1]
    assert not [p for p in tmp_path.rglob(".*") if ".tmp-" in p.name or ".staging-" in p.name], "a part-file was left"
    if command == "run":
        assert _study_state(out) == before
    else:
        assert not out.exists()


def test_held_signals_come_when_the_outermost_block_ends_and_every_handler_comes_back(sigint_raises):
    """A SIGTERM inside nested held() blocks (inside a command's handled()) is delivered once, when
    the outer block ends, as an Interrupted; afterwards each signal has its handler again, and a
    SIGTERM then raises at once."""
    from cogsym.interrupts import Interrupted, handled, held

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    reached = []
    with handled():
        with pytest.raises(Interrupted) as exc:
            with held():
                with held():
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(0.05)
                reached.append("inner ended")
                time.sleep(0.05)
                reached.append("outer's body ended")
        assert exc.value.signum == signal.SIGTERM and reached == ["inner ended", "outer's body ended"]
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
    assert {s: signal.getsignal(s) for s in before} == before
