"""`cogsym run`'s results under signals, kills and a full disk: a result is whole under its final
name or absent, the old results stay until the new ones are installed, and the exit code and the
message say which."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cogsym import cli
from cogsym.compile.runtime import load
from cogsym.declare.params import Params
from cogsym.files import digest_tree
from cogsym.sim.trajectory import read
from cogsym.study.paper import run_study



ROOT = Path(__file__).resolve().parent.parent


#: a short study: every phase of `cogsym run` (runs, tables, figures, claims) in a few seconds
#: a short study with a small envelope search (the envelope is not what these tests are about)
SHORT_TOML = ('[sim]\nT_total_s = 1.0\n[scenario]\ndisturbance_windows_s = [[0.3, 0.6]]\nfault_start_s = 0.5\n'
              '[envelope]\nsamples = 500\nrefine_rounds = 1\nhold_states = 10\n')


def _sigint_as_a_terminal_sends_it() -> None:
    """SIGINT's default disposition, in a child before it runs (``preexec_fn``): a shell starts
    background jobs (``cmd &`` without job control, ``nohup``) with SIGINT ignored, which Python
    then keeps, and the child would not see the test's Ctrl-C at all."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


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
