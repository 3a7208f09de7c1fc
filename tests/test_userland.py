"""What a user's everyday commands and names promise: parameters as TOML, a missing extra named,
where builds go, tables, and the figures of any trajectory file."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import cogsym
from cogsym import cli
from cogsym.compile import builds
from cogsym.errors import EXTRAS, MissingExtraError, require_extra
from cogsym.study.tables import markdown_table


@pytest.mark.parametrize("name", ["paper_2link", "planar_3link"])
def test_params_as_toml_read_back_to_the_models_parameters(name, capsys, tmp_path):
    params = cogsym.model_spec(name).params
    for comments in (True, False):
        assert cogsym.Params.from_dict(tomllib.loads(params.to_toml(comments))).to_dict() == params.to_dict()
    assert cli.main(["params", "--model", name]) == 0
    out = capsys.readouterr().out
    assert "# allowed: a list of masses > 0 kg [kg]" in out and "[uncertainty]" in out
    path = tmp_path / "p.toml"
    path.write_text(out)
    assert cogsym.Params.from_toml(path).to_dict() == params.to_dict()


def test_a_missing_extra_is_named_with_its_install_command(monkeypatch, tmp_path):
    monkeypatch.setitem(EXTRAS, "campaign", ("cogsym-no-such-distribution",))
    with pytest.raises(MissingExtraError, match=r"cogsym campaign needs the \[campaign\] extra .*"
                                                r"pip install 'cogsym\[campaign\]'"):
        require_extra("campaign", "cogsym campaign")
    monkeypatch.delitem(vars(cogsym), "load_campaign", raising=False)
    with pytest.raises(MissingExtraError, match="cogsym.load_campaign needs the"):
        cogsym.load_campaign
    assert cli.main(["campaign", str(tmp_path / "x.toml"), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()


def test_builds_go_where_asked_then_the_environment_then_the_checkout_then_the_cache(monkeypatch, tmp_path):
    checkout = tmp_path / "checkout"
    checkout.mkdir()
    monkeypatch.setattr(builds, "_CHECKOUT", checkout)
    monkeypatch.delenv("COGSYM_BUILD_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert builds.default_build_dir() == tmp_path / "cache" / "cogsym" / "builds"
    (checkout / "build.py").write_text("")
    (checkout / "pyproject.toml").write_text("")
    assert builds.default_build_dir() == checkout / "generated"
    monkeypatch.setenv("COGSYM_BUILD_DIR", str(tmp_path / "env"))
    assert builds.default_build_dir() == tmp_path / "env"
    assert builds.default_build_dir(tmp_path / "asked") == tmp_path / "asked"


def test_tables_format_every_cell_one_way():
    table = markdown_table(("a", "b", "c", "d", "e", "f"), [[3, 0.123456, float("nan"), True, np.bool_(False),
                                                             "x|y"], [np.int64(7), 1e-9, -2.0, False, "z", ""]])
    rows = [[c.strip() for c in line.strip("|").split(" | ")] for line in table.splitlines()]
    assert rows[0] == ["a", "b", "c", "d", "e", "f"] and set(table.splitlines()[1]) == {"|", "-"}
    assert rows[2] == ["3", "0.1235", "nan", "yes", "no", "x\\|y"]
    assert rows[3] == ["7", "1e-09", "-2", "no", "z", ""]


def test_plot_draws_any_trajectory_file_even_without_a_label(tmp_path, build_dir, capsys):
    params = cogsym.Params.from_dict({"sim": {"T_total_s": 0.3}})
    loaded = cogsym.load(cogsym.paper_2link(params), build_dir=build_dir)
    traj = cogsym.simulate(loaded, params, cogsym.RunSpec("fault", "proposed"))
    del traj.meta["label"]  # as files written before the label was recorded
    path = traj.write(tmp_path / "old.csv")
    assert cli.main(["plot", str(path), "--out", str(tmp_path / "figs")]) == 0
    pngs = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    assert pngs == [f"old_{k}.png" for k in ("authority", "barriers", "human", "path", "torques")]
    assert all((tmp_path / "figs" / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)
