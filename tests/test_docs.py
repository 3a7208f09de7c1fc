"""Every code block of the README and the documentation runs, and the site builds.

A fenced block's language says what it is: ``python`` blocks are executed in order, one
namespace per page, in a temporary directory; ``bash`` blocks run in bash there (``set -e``);
``toml`` blocks must parse. ``text`` blocks are output, not code. A block that is not meant to
run says so on the line before its fence: ``<!-- not run: REASON -->``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
RUN = {"python", "bash", "toml"}
NOT_CODE = {"text"}
FENCE = re.compile(r"^(?P<indent> *)```(?P<lang>[\w+-]*)[^\n]*$")
SKIP = re.compile(r"^\s*<!-- not run: (?P<reason>.+?) -->\s*$")


def blocks(text: str) -> list[dict]:
    """The fenced blocks of a Markdown text: language, code, line, and why it is not run (or None)."""
    out, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, start = len(m["indent"]), i
        j = i + 1
        while j < len(lines) and not re.match(rf"^ {{{indent}}}```\s*$", lines[j]):
            j += 1
        skip = SKIP.match(lines[start - 1]) if start > 0 else None
        out.append({"lang": m["lang"], "line": start + 1, "skip": skip["reason"] if skip else None,
                    "code": "\n".join(ln[indent:] for ln in lines[start + 1:j])})
        i = j + 1
    return out


def test_the_block_reader_finds_languages_and_reasons():
    text = "a\n```python\nx = 1\n```\n<!-- not run: slow -->\n```bash\ncogsym run\n```\n  ```text\n  out\n  ```\n"
    got = [(b["lang"], b["line"], b["skip"], b["code"]) for b in blocks(text)]
    assert got == [("python", 2, None, "x = 1"), ("bash", 6, "slow", "cogsym run"), ("text", 9, None, "out")]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_code_block_of_the_page_runs(page, tmp_path, build_dir, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COGSYM_BUILD_DIR", str(build_dir))
    env = os.environ | {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
                        "MPLBACKEND": "Agg"}
    namespace: dict = {"__name__": "__docs__"}
    for b in blocks(page.read_text()):
        where = f"{page.relative_to(ROOT)}:{b['line']}"
        assert b["lang"] in RUN | NOT_CODE, f"{where}: a block needs a language ({', '.join(sorted(RUN | NOT_CODE))})"
        if b["lang"] in NOT_CODE or b["skip"]:
            continue
        if b["lang"] == "toml":
            tomllib.loads(b["code"])
        elif b["lang"] == "python":
            exec(compile(b["code"], where, "exec"), namespace)  # noqa: S102 - the docs' own examples
        else:
            res = subprocess.run(["bash", "-euo", "pipefail", "-c", b["code"]], cwd=tmp_path, env=env,
                                 capture_output=True, text=True, timeout=600)
            assert res.returncode == 0, f"{where}: exit {res.returncode}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"


def test_the_documentation_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs", reason="the [docs] extra (pip install -e '.[docs]'; [test] includes it)")
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_bytes()) <= 8000
