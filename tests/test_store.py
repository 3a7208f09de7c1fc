"""A campaign's store under faults: parts from elsewhere, damaged parts, a full disk, SIGTERM, bad sizes.

Each test does to ``DIR/runs.parquet`` what a user, a scheduler or a disk does, and holds the
store to its promise (cogsym.campaign.store): a part of another campaign is refused by name, a
damaged part is quarantined and its runs run again, a full disk is one clear error and the
campaign resumes, and the final rows are those of an undisturbed campaign.
"""

from __future__ import annotations

import errno
import io
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pa = pytest.importorskip("pyarrow", reason="pyarrow is not installed (pip install 'cogsym[campaign]')")
import pyarrow.parquet as pq  # noqa: E402

from cogsym.campaign import store as store_mod  # noqa: E402
from cogsym.campaign.engine import run_campaign  # noqa: E402
from cogsym.campaign.spec import INT64_MAX, campaign_from_dict  # noqa: E402
from cogsym.campaign.layout import QUARANTINE, RUNS  # noqa: E402
from cogsym.campaign.store import RunStore, damage  # noqa: E402
from cogsym.cli import main  # noqa: E402
from cogsym.errors import ParameterError, StoreError  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BASE = {"sim": {"T_total_s": 1.0}, "envelope": {"samples": 500, "refine_rounds": 1, "hold_states": 10}}
#: 6 runs in 3 parts of 2
TINY = {"campaign": {"scenarios": ["disturbance"], "humans": ["sine", "bang-bang"], "seeds": 3, "batch_size": 2}}


def _toml(data: dict) -> str:
    import json

    lines = []

    def table(name, t):
        lines.append(f"[{name}]")
        for k, v in t.items():
            if not isinstance(v, dict):
                lines.append(f"{json.dumps(k)} = {json.dumps(v)}")
        for k, v in t.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for name, t in data.items():
        table(name, t)
    return "\n".join(lines) + "\n"


def _command(tmp_path: Path, out: Path, build_dir, data: dict = TINY, workers: int = 0) -> list[str]:
    """``cogsym campaign``'s arguments for ``data`` (written to ``tmp_path``) into ``out`` on the base
    parameters BASE."""
    spec, base = tmp_path / "campaign.toml", tmp_path / "base.toml"
    spec.write_text(_toml(data))
    base.write_text(_toml(BASE))
    return ["campaign", str(spec), "--out", str(out), "--config", str(base), "--workers", str(workers),
            "--build-dir", str(build_dir)]


def _rows(out: Path) -> list[dict]:
    t = RunStore(out, None).read()
    return sorted(t.drop(["wall_s"]).to_pylist(), key=lambda r: r["run"])


def _uncompacted(camp, out, build_dir, monkeypatch):
    """Run ``camp`` into ``out``, leaving its parts as written (one per batch)."""
    with monkeypatch.context() as m:
        m.setattr(RunStore, "compact", lambda self: None)
        s = run_campaign(camp, out, workers=0, build_dir=build_dir, stream=io.StringIO(), report=False)
    assert s.complete and s.ran == 6
    return RunStore(out, None).parts()


def _write_part(out: Path, n: int, table) -> None:
    """``table`` as part ``n`` of ``out``'s store, named by its digest as cogsym names parts (a part
    made by hand that the digest check cannot tell from one cogsym wrote)."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    data = sink.getvalue().to_pybytes()
    (out / RUNS / f"part-{n:06d}-{store_mod.content_digest(data)}.parquet").write_bytes(data)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, build_dir):
    """The tiny campaign, undisturbed: the rows every disturbed run must end with."""
    out = tmp_path_factory.mktemp("store") / "ref"
    s = run_campaign(campaign_from_dict(TINY, BASE, name="tiny"), out, workers=0, build_dir=build_dir,
                     stream=io.StringIO(), report=False)
    assert s.complete and s.ran == 6 and s.errors == 0
    return out


def test_a_part_of_another_campaign_is_refused_by_name(tiny, tmp_path, build_dir, capsys):
    """A part copied from a campaign with the same columns (other seeds) into a finished one: the
    resume refuses it, naming the file, before any run; the rows stay the campaign's."""
    other = campaign_from_dict({"campaign": TINY["campaign"] | {"seeds": [7, 8, 9]}}, BASE, name="tiny")
    run_campaign(other, tmp_path / "other", workers=0, build_dir=build_dir, stream=io.StringIO(), report=False)
    out = tmp_path / "mine"
    shutil.copytree(tiny, out)
    before = _rows(out)
    foreign = RunStore(tmp_path / "other", None).parts()[0]
    copied = out / RUNS / foreign.name.replace("part-000000", "part-000009")
    shutil.copy(foreign, copied)
    cmd = _command(tmp_path, out, build_dir)
    code = main(cmd)
    err = capsys.readouterr().err
    assert code == 2 and f"{copied} belongs to another campaign" in err, err
    copied.unlink()
    assert _rows(out) == before
    # a file the dataset's readers would take that is no part at all
    (out / RUNS / "extra.parquet").write_bytes(foreign.read_bytes())
    assert main(cmd) == 2
    assert "extra.parquet is not a part cogsym wrote" in capsys.readouterr().err


def test_a_resume_with_other_base_parameters_names_them(tiny, tmp_path, capsys):
    out = tmp_path / "mine"
    shutil.copytree(tiny, out)
    changed = BASE | {"control": {"Kp": 50.0}}
    with pytest.raises(ParameterError) as exc:
        run_campaign(campaign_from_dict(TINY, changed, name="tiny"), out, workers=0, stream=io.StringIO())
    msg = str(exc.value)
    assert "run with other base parameters (--config): control.Kp (not given in" in msg and "50.0 now" in msg, msg
    assert "would delete its 6 finished runs" in msg and _rows(out) == _rows(tiny)


@pytest.mark.parametrize("how", ["truncated", "flipped byte"])
def test_a_damaged_part_is_quarantined_and_its_runs_run_again(tiny, tmp_path, build_dir, monkeypatch, capsys, how):
    out = tmp_path / "out"
    camp = campaign_from_dict(TINY, BASE, name="tiny")
    parts = _uncompacted(camp, out, build_dir, monkeypatch)
    assert len(parts) == 3
    hit = parts[1]
    data = bytearray(hit.read_bytes())
    if how == "truncated":
        hit.write_bytes(bytes(data[: len(data) // 2]))
    else:  # a byte of the first column chunk's data (after the 4-byte magic and the page header)
        data[40] ^= 0x01
        hit.write_bytes(bytes(data))
    assert damage(hit) is not None and "content changed" in damage(hit)
    assert main(["campaign", "--verify", str(out)]) == 1
    assert f"{hit} is damaged" in capsys.readouterr().out
    with pytest.raises(ParameterError, match="is damaged"):
        store_mod.read_row(f"{out / RUNS}:2")
    stream = io.StringIO()
    s = run_campaign(camp, out, workers=0, build_dir=build_dir, stream=stream, report=False)
    assert f"moved {hit.name} to {out / QUARANTINE}" in stream.getvalue()
    assert s.complete and s.ran == 2, "only the damaged part's two runs run again"
    assert (out / QUARANTINE / hit.name).is_file() and (out / QUARANTINE / f"{hit.name}.why.txt").is_file()
    assert _rows(out) == _rows(tiny)
    assert main(["campaign", "--verify", str(out)]) == 0, capsys.readouterr().out


def test_a_quarantined_retry_runs_its_errors_again(tiny, tmp_path, build_dir, monkeypatch):
    """A run that raised, fixed by --retry-errors in a later part, which is then damaged: the old
    error row is that run's last again, so the resume runs it again (and says why) instead of
    counting the campaign complete with the error; a resume cut short passes that on to the next."""
    import cogsym.campaign.runner as runner

    out = tmp_path / "out"
    camp = campaign_from_dict(TINY, BASE, name="tiny")
    real = runner.simulate

    def flaky(loaded, params, run, **kw):
        if run.seed == 1:
            raise RuntimeError("injected failure")
        return real(loaded, params, run, **kw)

    with monkeypatch.context() as m:
        m.setattr(runner, "simulate", flaky)
        _uncompacted(camp, out, build_dir, monkeypatch)
    with monkeypatch.context() as m:
        m.setattr(RunStore, "compact", lambda self: None)
        s = run_campaign(camp, out, workers=0, build_dir=build_dir, stream=io.StringIO(), report=False,
                         retry_errors=True)
    assert s.ran == 2
    retry = RunStore(out, None).parts()[-1]
    retry.write_bytes(retry.read_bytes()[:100])
    import cogsym.campaign.engine as engine

    with monkeypatch.context() as m:  # the session that quarantines is cut short before any run
        m.setattr(engine, "run_batch", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
        with pytest.raises(KeyboardInterrupt):
            run_campaign(camp, out, workers=0, build_dir=build_dir, stream=io.StringIO(), report=False)
    assert (out / QUARANTINE / retry.name).is_file()
    stream = io.StringIO()  # the next session, with nothing left to quarantine, still runs the error rows again
    s = run_campaign(camp, out, workers=0, build_dir=build_dir, stream=stream, report=False)
    assert "the 2 runs whose row is an error run again too" in stream.getvalue(), stream.getvalue()
    assert s.ran == 2 and _rows(out) == _rows(tiny)


def test_parts_of_cogsym_0_1_and_parts_with_other_columns_are_named(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(tiny, out)
    part = RunStore(out, None).parts()[0]
    old = part.with_name("part-000000-0123abcd.parquet")  # 0.1.0 named parts by a random token
    part.rename(old)
    with pytest.raises(ParameterError, match="was written by cogsym 0.1.0"):
        run_campaign(campaign_from_dict(TINY, BASE, name="tiny"), out, workers=0, stream=io.StringIO())
    old.rename(part)
    _write_part(out, 1, pq.read_table(part).drop(["J_e"]))  # the campaign's identity, not its columns
    assert main(["campaign", "--verify", str(out)]) == 1
    assert "has other columns than this campaign's" in capsys.readouterr().out


def test_verify_finds_a_row_whose_spec_was_changed(tiny, tmp_path, capsys):
    """A part rewritten by hand with a consistent digest in its name still fails --verify when one
    row's spec columns no longer give its run_id."""
    out = tmp_path / "out"
    shutil.copytree(tiny, out)
    part = RunStore(out, None).parts()[0]
    table = pq.read_table(part)
    seeds = table.column("seed").to_pylist()
    seeds[0] += 100
    table = table.set_column(table.schema.get_field_index("seed"), "seed", pa.array(seeds, pa.int64()))
    part.unlink()
    _write_part(out, 0, table)
    assert main(["campaign", "--verify", str(out)]) == 1
    assert "run 0: its spec columns' digest is" in capsys.readouterr().out


def test_the_estimate_times_a_new_campaign_by_the_run_times_measured_on_this_machine(tiny, build_dir, tmp_path):
    """After the tiny campaign, another campaign of the same build is timed before it starts, from
    the per-run times the tiny one left in the build directory; one of a build never run is not."""
    from cogsym.campaign.engine import _add_run_times, estimate, read_run_times, run_times_key

    times = read_run_times(build_dir)
    bigger = campaign_from_dict({"campaign": TINY["campaign"] | {"seeds": 300}}, BASE, name="bigger")
    line = estimate(bigger, None, None, 2, times)[1]
    total, count = times[run_times_key(bigger.builds[0].key, "c", "model")]
    assert count >= 6 and line.startswith("time: about ") and f"at {total / count * 1e3:.0f} ms per run" in line, line
    other = campaign_from_dict({"campaign": TINY["campaign"] | {"params": {"control.Kp": [77.0]}}}, BASE, name="o")
    assert estimate(other, None, None, 2, times)[1].startswith("time: not measured yet for 1 of its 1 builds")
    assert "of work in all (the cluster's workers share it)" in estimate(bigger, None, None, None, times)[1]
    # a sample meets some builds only: the time counts those
    sweep = {"campaign": TINY["campaign"] | {"samples": 3, "params": {"control.Kp": [100.0, 77.0, 60.0, 50.0]}}}
    sampled = campaign_from_dict(sweep, BASE, name="s")
    met = {int(i) // (sampled.product_size // 4) for i in sampled.indices()}
    assert len(met) < 4 and f"of its {len(met)} builds" in estimate(sampled, None, None, 2, times)[1]
    # entries that are not run times are left out, and an unreadable file is not written over
    odd = tmp_path / "odd"
    odd.mkdir()
    (odd / "campaign-run-times.json").write_text('{"a": [1.0, 0], "b": [NaN, 2], "c": [-1, 2], "d": [2.0, 4]}')
    assert read_run_times(odd) == {"d": [2.0, 4.0]}
    (odd / "campaign-run-times.json").write_text("{not json")
    _add_run_times(odd, {"e": [1.0, 1.0]})
    assert (odd / "campaign-run-times.json").read_text() == "{not json"


def test_seeds_beyond_the_store_and_huge_grids_are_refused_before_anything(tmp_path, capsys):
    for seeds in ([2**64 - 1], 2**64 - 1, [INT64_MAX + 1], INT64_MAX + 1):
        with pytest.raises(ParameterError, match=r"campaign.seeds = .*2\^63"):
            campaign_from_dict({"campaign": {"seeds": seeds}}, BASE)
    with pytest.raises(ParameterError, match="its run numbers would pass the store's int64"):
        campaign_from_dict({"campaign": {"seeds": INT64_MAX, "samples": 10}}, BASE)  # 2 x (2^63 - 1) runs
    with pytest.raises(ParameterError, match="its run numbers would pass the store's int64"):
        campaign_from_dict({"campaign": {"seeds": 2**62, "samples": 10}}, BASE)  # exactly 2^63 runs
    largest = campaign_from_dict({"campaign": {"seeds": [INT64_MAX]}}, BASE)  # the largest seed passes, and is stored
    store = RunStore(tmp_path / "big", store_mod.schema(largest.barriers), largest.identity())
    store.append(largest.runs())
    assert store.read(["seed"]).column("seed").to_pylist() == [INT64_MAX, INT64_MAX]
    spec = tmp_path / "huge.toml"
    spec.write_text(_toml({"campaign": {"seeds": 10**12}}))
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "campaign huge: 2000000000000 runs (1 x 1 x 2 x 1 x 1 x 1 x 1000000000000)" in err, err
    assert re.search(r"disk: about [0-9.]+ TB for the rows in 20000000000 parts", err) and "NOT ENOUGH" in err, err
    assert "more than campaign.max_runs = 100000: pass --yes" in err, err
    assert not out.exists()


def test_a_full_disk_is_one_clear_error_and_the_campaign_resumes(tiny, tmp_path, build_dir, monkeypatch, capsys):
    """ENOSPC inside the store's write of its second part (at the fsync, where a file system with
    delayed allocation reports it): exit 3, one line naming the part and the space it needed,
    nothing half-written; once the disk has room, the same command finishes the campaign."""
    import cogsym.files as files

    out = tmp_path / "out"
    cmd = _command(tmp_path, out, build_dir)
    real, parts = files.os.fsync, []

    def full(fd):
        if ".part-" in os.readlink(f"/proc/self/fd/{fd}"):
            parts.append(fd)
            if len(parts) == 2:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(files.os, "fsync", full)
    assert main(cmd) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err[-1:]) == 1 and err[-1].startswith(f"cogsym: error: disk full: writing {out / RUNS}/part-000001-"), err
    assert "needing " in err[-1] and "free some space and run the same command again" in err[-1]
    assert not list((out / RUNS).glob(".*tmp*")), "a half-written part was left"
    assert len(RunStore(out, None).parts()) == 1
    monkeypatch.setattr(files.os, "fsync", real)
    assert main(cmd) == 0
    assert _rows(out) == _rows(tiny)


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (from /proc)."""
    kids, found = {pid}, set()
    while kids:
        parent = kids.pop()
        for p in Path("/proc").iterdir():
            if p.name.isdigit():
                try:
                    stat = (p / "stat").read_text()
                except OSError:
                    continue
                if int(stat.rsplit(")", 1)[1].split()[1]) == parent:
                    found.add(int(p.name))
                    kids.add(int(p.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigterm_stops_a_dask_campaign_its_workers_and_keeps_every_part(tmp_path, build_dir):
    """SIGTERM (what Slurm, docker stop and timeout send) to a campaign on a LocalCluster once a part
    is written: exit 143, every worker process gone, every part whole; the resume runs the rest
    and ends with the rows of an undisturbed campaign."""
    many = {"campaign": TINY["campaign"] | {"seeds": 20, "batch_size": 1}}  # 40 runs, 40 parts
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cogsym.cli", *_command(tmp_path, out, build_dir, many, workers=2)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while proc.poll() is None and not list((out / RUNS).glob("part-*")) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read()
    workers = _children(proc.pid)
    assert workers, "the campaign started no worker process"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "interrupted (SIGTERM)" in err, err
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)], "a worker outlived its campaign"
    parts = RunStore(out, None).parts()
    assert parts and all(damage(p) is None for p in parts)
    kept = len(RunStore(out, None).read(["run"]))
    camp = campaign_from_dict(many, BASE, name="many")
    s = run_campaign(camp, out, workers=0, build_dir=build_dir, stream=io.StringIO(), report=False)
    assert s.skipped == kept < 40 and s.complete
    run_campaign(camp, tmp_path / "ref", workers=0, build_dir=build_dir, stream=io.StringIO(), report=False)
    assert _rows(out) == _rows(tmp_path / "ref")


def test_a_part_that_reads_back_otherwise_than_written_does_not_count(tmp_path, monkeypatch):
    """A file system that loses bytes of a write (here: keeps half): the part is read back before it
    counts as done, and the write is an error naming it."""
    import contextlib

    camp = campaign_from_dict(TINY, BASE, name="tiny")
    store = RunStore(tmp_path, store_mod.schema(camp.barriers), camp.identity())
    real = store_mod.atomic_open

    @contextlib.contextmanager
    def lossy(path, mode, **kw):
        with real(path, mode, **kw) as fh:
            yield type("Half", (), {"write": lambda self, data: fh.write(data[: len(data) // 2])})()

    monkeypatch.setattr(store_mod, "atomic_open", lossy)
    with pytest.raises(StoreError, match="was not stored whole"):
        store.append(camp.runs())
    assert store.parts() == [] and len(list((tmp_path / QUARANTINE).glob("*.parquet"))) == 1


@pytest.fixture
def small_disk(tmp_path):
    """A 30 kB tmpfs (a real file system that fills), where this process may mount one (root with
    CAP_SYS_ADMIN, as in CI's container); skipped elsewhere. ``resize(kb)`` changes its size."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if shutil.which("mount") is None or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=30k", "tmpfs", str(mnt)],
                                                       capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (not root, or no CAP_SYS_ADMIN): the monkeypatched ENOSPC test covers it")

    def resize(kb: int) -> None:
        subprocess.run(["mount", "-o", f"remount,size={kb}k", str(mnt)], check=True)

    yield mnt, resize
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_real_full_disk_stops_the_campaign_cleanly_and_it_resumes(tiny, tmp_path, build_dir, small_disk, capsys):
    mnt, resize = small_disk
    out = mnt / "out"
    cmd = _command(tmp_path, out, build_dir)
    assert main(cmd) == 3
    err = capsys.readouterr().err
    assert "NOT ENOUGH, free some space first" in err, err  # said before the first run
    assert f"cogsym: error: disk full: writing {out / RUNS}/part-" in err and "free there" in err, err
    assert not [p for p in out.rglob(".*tmp*")], "a half-written file was left"
    resize(20_000)  # the rows, the report and its replays
    assert main(cmd) == 0
    assert _rows(out) == _rows(tiny)
    assert main(["campaign", "--verify", str(out)]) == 0


def test_verify_waits_for_no_campaign_and_says_one_is_writing(tiny, tmp_path, capsys):
    """--verify while another process holds the campaign's lock (a campaign writing) says so and
    checks nothing; once it is gone, the store passes. (--from-row lists the parts again when a
    compaction removes one under it.)"""
    from cogsym.campaign.layout import LOCK

    out = tmp_path / "out"
    shutil.copytree(tiny, out)
    code = subprocess.Popen([sys.executable, "-c", f"import time\nfrom cogsym.files import locked\n"
                             f"with locked(__import__('pathlib').Path({str(out / LOCK)!r})):\n"
                             f"    print('held', flush=True); time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert code.stdout.readline().strip() == "held"
        assert main(["campaign", "--verify", str(out)]) == 1
        assert f"a cogsym campaign is writing into {out}" in capsys.readouterr().out
    finally:
        code.kill()
        code.wait()
    assert main(["campaign", "--verify", str(out)]) == 0  # the writer is gone


def test_from_row_lists_the_parts_again_when_a_compaction_removes_one(tiny, tmp_path, monkeypatch):
    out = tmp_path / "out"
    shutil.copytree(tiny, out)
    camp = campaign_from_dict(TINY, BASE, name="tiny")
    store = RunStore(out, store_mod.schema(camp.barriers), camp.identity())
    store.append(RunStore(out, None).read().to_pylist())  # a second part with every run, as before a compaction
    first, second = store.parts()
    real, calls = store_mod.damage, []

    def compacted_meanwhile(p):
        calls.append(p)
        if len(calls) == 1:
            p.unlink()  # the compaction removes the old part between the listing and the read
        return real(p)

    monkeypatch.setattr(store_mod, "damage", compacted_meanwhile)
    row = store_mod.read_row(f"{out / RUNS}:2")
    assert row["run"] == 2 and calls[:2] == [first, second] and not first.exists()
