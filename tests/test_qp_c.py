"""The QP of the C step as its own C unit: cogsym_qp.h compiled strictly and tested in C."""

import subprocess
from importlib import resources
from pathlib import Path

HERE = Path(__file__).resolve().parent


def test_qp_header_passes_its_c_tests(tmp_path):
    header = resources.files("cogsym.codegen").joinpath("templates", "cogsym_qp.h")
    (tmp_path / "cogsym_qp.h").write_text(header.read_text())
    cmd = ["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(tmp_path),
           str(HERE / "c" / "test_qp.c"), "-o", str(tmp_path / "test_qp"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    run = subprocess.run([str(tmp_path / "test_qp")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    last = run.stdout.strip().splitlines()[-1]  # "N passed, M failed"
    passed, failed = (int(w) for w in last.replace(",", "").split() if w.isdigit())
    assert failed == 0 and passed > 20_000, run.stdout
