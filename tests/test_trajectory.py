"""cogsym.sim.trajectory: an incomplete or damaged file is refused, and an interrupt while one is
written stays an interrupt."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.errors import ParameterError
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.sim.trajectory import read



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
    gc.collect()  # the half-written ZipFile's __del__ here, under this test's filter, not in a later test
