"""Builds under faults (cogsym.compile.builds, build.py): a truncated, deleted or damaged build is
detected and rebuilt, never loaded; a build directory that cannot be written, a compile killed midway,
concurrent repairs, a missing compiler and Ctrl-C inside an extension's import each end as their
message says."""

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

from cogsym.compile.builds import (
    BuildError,
    check_build,
    ensure_build,
    load_module,
    outcome,
)
from cogsym.compile.runtime import load
from cogsym.declare.registry import paper_2link
from cogsym.symbolic.model import build_model



ROOT = Path(__file__).resolve().parent.parent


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
