"""Generate -> compile -> load round trip, build reuse and failure messages."""

import numpy as np
import pytest
from conftest import N_STATES, pick, random_inputs

from cogsym import buildtool
from cogsym.compile.builds import ensure_build, generate_for
from cogsym.compile.runtime import load
from cogsym.compile.toolchain import CFLAGS, Toolchain
from cogsym.declare.params import Params
from cogsym.declare.spec import paper_spec
from cogsym.errors import BuildError, CompilerNotFoundError
from cogsym.symbolic.model import build_model

# Same expression graph, evaluated by gcc -O2 (no fast-math) and by CasADi's VM: only
# operation order may differ, so a few ulps relative to the magnitude.
C_VS_CASADI_RTOL = 1e-12


def test_compiled_equals_casadi_for_every_function(model, compiled, interpreted, rng):
    for short in model.functions:
        c_fn, py_fn = compiled[short], interpreted[short]
        for _ in range(N_STATES):
            values = random_inputs(rng, model)
            # the hold rows' input z is what hold_state makes of a state (an arbitrary z is no state's)
            values["z"] = interpreted["hold_state"](**pick(values, interpreted["hold_state"]))["z"]
            inp = pick(values, c_fn)
            out_c, out_py = c_fn(**inp), py_fn(**inp)
            assert out_c.keys() == out_py.keys()
            for k in out_c:
                assert out_c[k].shape == out_py[k].shape, f"{short}.{k}"
                scale = max(1.0, float(np.max(np.abs(out_py[k]))))
                err = float(np.max(np.abs(out_c[k] - out_py[k])))
                assert err <= C_VS_CASADI_RTOL * scale, f"{short}.{k}: {err:.2e}"


def test_bound_call_writes_outputs_in_place(model, compiled, interpreted, rng):
    call = compiled["rows"].bind()
    inp = pick(random_inputs(rng, model), compiled["rows"])
    for k, v in inp.items():
        call.inputs[k][...] = v
    call()
    ref = interpreted["rows"](**inp)
    for k in ref:
        np.testing.assert_allclose(call.outputs[k], ref[k], rtol=C_VS_CASADI_RTOL, atol=C_VS_CASADI_RTOL)


def test_a_batched_function_equals_its_mapped_casadi_call_and_broadcasts_one_column(build_dir, rng):
    """LoadedModel.mapped (numpy buffers, no DM) gives what CasADi's own mapped call gives, for full arguments and
    for arguments of one column's size or a number (the same for every column), and refuses a wrong count."""
    import casadi as cs

    loaded = load(paper_spec(), build_dir=build_dir)
    count = 7
    batched = loaded.mapped("rows", count)
    f = cs.external(f"{loaded.model.name}_rows", str(loaded.build.library)).map(count)
    nx = loaded.model.system.nx
    x = rng.uniform(-1.0, 1.0, (nx, count))
    x[2 * loaded.model.system.n:] = rng.uniform(0.0, 1.0, (nx - 2 * loaded.model.system.n, count))
    for args in ((x, rng.uniform(0.2, 0.8, (1, count)), rng.uniform(0, 1, (1, count)), np.zeros((1, count)), 1.0),
                 (x, 0.5, 0.3, 0.0, np.array([[2.0]]))):
        for got, ref in zip(batched(*args), f(*args)):
            np.testing.assert_allclose(got, np.asarray(ref), rtol=0, atol=0)
    with pytest.raises(ValueError, match="arguments"):
        batched(x)


def test_missing_or_unknown_inputs_are_named(compiled):
    with pytest.raises(ValueError, match="missing .*tau_h_max"):
        compiled["rows"](x=np.zeros(compiled.model.system.nx), alpha=0.3, c_task=0.0, f_int=0.0)
    with pytest.raises(ValueError, match="unknown alpah"):
        compiled["g"](x=np.zeros(compiled.model.system.nx), alpah=0.3)
    with pytest.raises(ValueError, match="expected"):
        compiled["g"](x=np.zeros(3), alpha=0.3)


def test_two_models_in_one_process(build_dir):
    a = load(build_model(paper_spec("paper_2link")), build_dir=build_dir)
    from cogsym.declare.registry import planar_3link

    b = load(build_model(planar_3link()), build_dir=build_dir)
    ra = a["rows"](x=np.zeros(6) + 0.1, alpha=0.3, c_task=0.0, f_int=0.0, tau_h_max=1.0)
    rb = b["rows"](x=np.zeros(8) + 0.1, alpha=0.3, c_task=0.0, f_int=0.0, tau_h_max=1.0)
    assert ra["A"].shape == (len(a.model.barrier_names), 3) and rb["A"].shape == (len(b.model.barrier_names), 4)


def test_edit_rebuilds_and_revert_reuses(tmp_path):
    state = dict(x=[0.3, 0.5, 0.1, -0.2, 0.8, 0.7], alpha=0.4, c_task=0.0, f_int=0.0, tau_h_max=1.0)
    base = build_model(paper_spec())
    first = ensure_build(base, tmp_path)
    assert not first.reused
    edited = build_model(paper_spec(params=Params().override(arm={"masses_kg": (1.3, 0.5)})))
    second = ensure_build(edited, tmp_path)
    assert not second.reused and second.source.hash != first.source.hash
    out_base = load(base, build_dir=tmp_path)["rows"](**state)
    out_edit = load(edited, build_dir=tmp_path)["rows"](**state)
    assert not np.allclose(out_base["b"], out_edit["b"]), "a heavier link must change the rows"
    before = sorted(p.name for p in tmp_path.iterdir() if p.suffix != ".lock")  # each build's lock file stays
    third = ensure_build(build_model(paper_spec()), tmp_path)
    assert third.reused and third.path == first.path
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix != ".lock") == before, "reuse must not write anything"
    assert len(before) == 2 and not any(n.startswith(".") for n in before), "no temporary build left behind"


def test_generation_is_byte_identical(tmp_path):
    one = generate_for(build_model(paper_spec()))
    two = generate_for(build_model(paper_spec()))
    assert one.hash == two.hash
    assert one.files == two.files
    info = ensure_build(build_model(paper_spec()), tmp_path)
    for name, text in one.files.items():
        assert (info.path / name).read_bytes() == text.encode()
    for name, text in one.files.items():
        assert str(tmp_path) not in text, f"{name} contains an absolute path"


def test_a_large_model_is_generated_in_balanced_parts_and_a_small_one_in_one():
    """The Panda's hot Functions go into several files (up to MAX_PARTS) and its cold ones (the per-barrier Lie
    derivatives, C) into files of their own, compiled at COLD_OPTIMISATION; each Function once,
    the parts within one Function's size of each other (the greedy deal), the same bytes on every
    generation; the 2-link arm's hot Functions stay in one file."""
    from cogsym.codegen.functions import COLD_OPTIMISATION, MAX_PARTS, is_cold, split_functions
    from cogsym.compile.builds import CompileJob
    from cogsym.declare.registry import model_spec

    small = generate_for(build_model(paper_spec()))
    assert [f for f in small.files if f.endswith(".c") and "_part" in f] == []
    panda = build_model(model_spec("panda"))
    hot = [f for k, f in panda.functions.items() if not is_cold(k)]
    cold = {k for k in panda.functions if is_cold(k)}
    assert {"coriolis", "hold_margin", "hold_state"} <= cold
    assert all(k.startswith("lie_") for k in cold - {"coriolis", "hold_margin", "hold_state"})
    assert "rows" not in cold and "control" not in cold
    parts = split_functions(hot)
    assert 2 <= len(parts) <= MAX_PARTS
    assert sorted(f.name() for p in parts for f in p) == sorted(f.name() for f in hot)
    loads = [sum(f.n_instructions() for f in p) for p in parts]
    assert max(loads) - min(loads) <= max(f.n_instructions() for f in hot), loads
    print(f"\npanda: {sum(loads)} hot instructions in {len(parts)} parts of {loads}")
    one, two = generate_for(panda), generate_for(build_model(model_spec("panda")))
    assert one.files == two.files and one.hash == two.hash
    assert sum(name.startswith("panda_part") for name in one.files) == len(parts) - 1
    cold_files = [name for name in one.files if name.startswith("panda_cold")]
    assert cold_files and all(f"panda_{k}" in "".join(one.files[c] for c in cold_files) for k in cold)
    job = CompileJob(("panda.c", *cold_files), "x.so", cold=tuple(cold_files))
    compiles, _ = job.commands("cc", ("-O2", "-fPIC"))
    assert [c[1] for c in compiles] == ["-O2"] + [COLD_OPTIMISATION] * len(cold_files)


def test_build_check_reports_missing_then_current_then_stale(tmp_path, monkeypatch, capsys):
    assert buildtool.main(["--check", "--build-dir", str(tmp_path), "--model", "paper_2link"]) == 1
    assert "MISSING" in capsys.readouterr().out
    assert buildtool.main(["--build-dir", str(tmp_path), "--model", "paper_2link"]) == 0
    assert "compiled" in capsys.readouterr().out
    assert buildtool.main(["--build-dir", str(tmp_path), "--model", "paper_2link"]) == 0
    assert "reused (no compile)" in capsys.readouterr().out
    assert buildtool.main(["--check", "--build-dir", str(tmp_path), "--model", "paper_2link"]) == 0
    # edit the registered model: the existing build is now stale
    heavier = lambda params=None: paper_spec(params=Params().override(arm={"masses_kg": (1.0, 0.9)}))
    monkeypatch.setitem(buildtool.MODELS, "paper_2link", heavier)
    assert buildtool.main(["--check", "--build-dir", str(tmp_path), "--model", "paper_2link"]) == 1


def test_missing_compiler_is_explained_and_casadi_backend_still_works(tmp_path):
    model = build_model(paper_spec())
    with pytest.raises(CompilerNotFoundError) as err:
        load(model, build_dir=tmp_path, toolchain=Toolchain(cc="cogsym-no-such-cc"))
    assert "cogsym-no-such-cc" in str(err.value) and "backend='casadi'" in str(err.value)
    out = load(model, backend="casadi")["rows"](x=np.zeros(6), alpha=0.3, c_task=0.0, f_int=0.0, tau_h_max=1.0)
    assert np.all(np.isfinite(out["b"]))


def test_failed_compile_shows_command_and_compiler_message(tmp_path):
    bad = Toolchain(cflags=CFLAGS + ("-fcogsym-no-such-option",))
    with pytest.raises(BuildError) as err:
        ensure_build(build_model(paper_spec()), tmp_path, bad)
    msg = str(err.value)
    assert "command:" in msg and "-fcogsym-no-such-option" in msg and "compiler said" in msg
    assert "unrecognized" in msg or "error" in msg
    # (only the build's lock file stays, by design: removing it could let two processes hold it)
    assert [p for p in tmp_path.iterdir() if p.suffix != ".lock"] == [], "a failed build leaves nothing behind"
