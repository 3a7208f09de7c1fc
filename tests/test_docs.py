"""Every code block of the README and the documentation runs, its printed numbers are the ones
the page shows, every figure of the results and theory pages comes from a record, and the site
builds.

**Code blocks.** A fenced block's language says what it is: ``python`` blocks are executed in
order, one namespace per page, in a temporary directory; ``bash`` blocks run in bash there
(``set -e``); ``toml`` blocks must parse. ``text`` blocks are output, not code. A block that is
not meant to run says so on the line before its fence: ``<!-- not run: REASON -->``.

**Printed output.** A ``text`` block whose fence is preceded by
``<!-- output (rtol=R, atol=A): REASON -->`` is what the nearest ``python`` or ``bash`` block above
it prints (its stdout), compared line by line: the text between the numbers must be the same (runs
of spaces count as one), each number must agree within ``rtol`` / ``atol`` (``math.isclose``),
and REASON says why that tolerance. ``...`` stands for any text within a line, and a line of
``...`` alone for any number of lines (a line that varies, a timing, a hash). A ``text`` block
with a digit in it right after a block that runs is taken to be its output: it needs the marker,
or ``<!-- not compared: REASON -->``.

**Figures.** Every figure of ``docs/results/*.md`` and ``docs/theory/*.md`` is one of:

* a value of a record the page reads (``docs/results/data/NAME.json``: the part of its results a
  ``<!-- results: NAME[.key.key] ... -->`` marker selects, and the command and wall time the hook
  prints above its table; a line ``<!-- record: NAME[.key.key] -->`` reads one without a table), as
  the page rounds it: a figure written with d decimals matches a value within half a unit of its
  last digit, a count of things only the same integer; a time (us, ms, s) also a value a thousand
  times larger or smaller, a percentage also a hundred times a fraction; the sign is not compared;
* a figure a test asserts: the line carries ``<!-- tested: tests/FILE.py -->`` and every figure in
  its scope occurs as a number in that file (``10,000`` matches ``10_000``);
* not a measurement: ``<!-- not measured: REASON -->`` (a setting, a parameter default, the
  arithmetic of a bound, a figure derived from others on the page: REASON says which).

A marker alone on its line covers the block it belongs to (the lines up to the blank lines
around it: a paragraph, a list or a table, with the marker right above it); a marker after text
covers its own line. The rendered tables are not in the page's source and are not checked.

What counts as a figure (the rule is meant to catch measurements, and to leave mathematics
alone): a number in prose that is written with a decimal point or an exponent (``0.01``,
``1e-6``, ``10⁶``, ``2 × 10⁵``), a factor (``x1.52``, ``1.8x``), an integer with thousands
separators (``10,080``), or an integer followed by a unit (``%``, ``ms``, ``us``, ``s``, ``N m``,
``rad``, ``m``, ``Hz``, minutes ...) or by a count of things measured (``25 steps``, ``21 runs``,
``200 random states``). Not figures: numbers in code blocks, code spans, ``$...$`` math, link
targets and HTML comments; other integers (equation numbers ``(15)``, ``N = 20``, ``k1 = 5``,
``2-link``, ``7-DOF``, exponents, indices); section, table, figure, theorem and issue numbers;
versions (``0.3.0``).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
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
OUTPUT = re.compile(r"^\s*<!-- output \((?P<tol>[^)]*)\): (?P<reason>.+?) -->\s*$")
NOT_COMPARED = re.compile(r"^\s*<!-- not compared: (?P<reason>.+?) -->\s*$")


def blocks(text: str) -> list[dict]:
    """The fenced blocks of a Markdown text: language, code, line, why it is not run (or None), and
    for an output block its tolerances and their reason (or None)."""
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
        before = lines[start - 1] if start > 0 else ""
        skip, output, uncompared = SKIP.match(before), OUTPUT.match(before), NOT_COMPARED.match(before)
        out.append({"lang": m["lang"], "line": start + 1, "skip": skip["reason"] if skip else None,
                    "code": "\n".join(ln[indent:] for ln in lines[start + 1:j]),
                    "output": _tolerances(output["tol"]) | {"reason": output["reason"]} if output else None,
                    "not_compared": uncompared["reason"] if uncompared else None})
        i = j + 1
    return out


def _tolerances(text: str) -> dict:
    tol = {"rtol": 0.0, "atol": 0.0}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, _, value = part.partition("=")
        assert key.strip() in tol, f"unknown tolerance {part!r} (rtol=, atol=)"
        tol[key.strip()] = float(value)
    return tol


def test_the_block_reader_finds_languages_and_reasons():
    text = "a\n```python\nx = 1\n```\n<!-- not run: slow -->\n```bash\ncogsym run\n```\n  ```text\n  out\n  ```\n"
    got = [(b["lang"], b["line"], b["skip"], b["code"]) for b in blocks(text)]
    assert got == [("python", 2, None, "x = 1"), ("bash", 6, "slow", "cogsym run"), ("text", 9, None, "out")]
    out = blocks("```python\nprint(1)\n```\n<!-- output (rtol=1e-3, atol=1e-9): seeded -->\n```text\n1\n```\n")[1]
    assert out["output"] == {"rtol": 1e-3, "atol": 1e-9, "reason": "seeded"}


# --- printed output ---------------------------------------------------------------------------

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)"
_TOKEN = re.compile(rf"(?P<wild>\.\.\.)|(?<![\w.])(?P<num>{_NUM})(?![\w.])|(?P<space>\s+)")


def _line_pattern(line: str) -> tuple[re.Pattern, list[str]]:
    """A regular expression for one expected line (numbers captured, ``...`` any text) and its numbers."""
    out, numbers, at = [], [], 0
    for m in _TOKEN.finditer(line):
        out.append(re.escape(line[at:m.start()]))
        if m["wild"]:
            out.append(".*?")
        elif m["num"]:
            out.append(rf"(?<![\w.])({_NUM})(?![\w.])")
            numbers.append(m["num"])
        else:
            out.append(r"\s+")
        at = m.end()
    out.append(re.escape(line[at:]))
    return re.compile("".join(out)), numbers


def compare_output(expected: str, printed: str, rtol: float = 0.0, atol: float = 0.0) -> list[str]:
    """How the printed text differs from what a page says it prints (empty: it does not)."""
    want = [ln.strip() for ln in expected.strip("\n").splitlines()]
    got = [ln.strip() for ln in printed.strip("\n").splitlines()]
    problems, i, any_lines = [], 0, False
    for w in want:
        if w == "...":
            any_lines = True
            continue
        pattern, numbers = _line_pattern(w)
        while any_lines and i < len(got) and not pattern.fullmatch(got[i]):
            i += 1
        m = pattern.fullmatch(got[i]) if i < len(got) else None
        if m is None:
            return [*problems, f"the page shows {w!r}; printed {got[i] if i < len(got) else 'nothing more'!r}"]
        for shown, value in zip(numbers, m.groups()):
            a, b = float(value), float(shown)
            if not (math.isclose(a, b, rel_tol=rtol, abs_tol=atol) or (math.isnan(a) and math.isnan(b))):
                problems.append(f"{w!r}: printed {value}, the page shows {shown} (rtol {rtol:g}, atol {atol:g})")
        i, any_lines = i + 1, False
    if not any_lines and i < len(got):
        problems.append(f"printed more than the page shows, from {got[i]!r}")
    return problems


def test_compare_output_finds_a_drifted_number_and_skips_what_may_vary():
    printed = "build m-0123abcd: reused\nloop: 21.3 ms\n  J_e   1.48214\n  J_s   0\n  min_h_v   3.90574\n  n 3\n"
    page = "build m-...: ...\n...\nJ_e 1.48214\n...\nmin_h_v 3.90574\n...\n"
    assert compare_output(page, printed) == []
    assert compare_output(page.replace("3.90574", "3.90580"), printed, rtol=1e-4) == []
    drift = compare_output(page.replace("3.90574", "3.86501"), printed, rtol=1e-3)
    assert len(drift) == 1 and "3.86501" in drift[0], drift
    assert compare_output("J_e 1.48214\n", printed)  # a line the page leaves out is not skipped silently
    assert compare_output(page.replace("min_h_v", "min_h_obs"), printed)  # a line the run no longer prints
    assert compare_output("x = [ 0.3  0.5 -1.]\n", "x = [ 0.3  0.5 -1.]\n") == []
    assert compare_output("a 2.45e-07\n", "a 2.46e-07\n", rtol=1e-2) == []


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_code_block_of_the_page_runs(page, tmp_path, build_dir, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COGSYM_BUILD_DIR", str(build_dir))
    env = os.environ | {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
                        "MPLBACKEND": "Agg"}
    namespace: dict = {"__name__": "__docs__"}
    printed = ran = None  # the last block's stdout, and whether the block just before this one ran
    for b in blocks(page.read_text()):
        where = f"{page.relative_to(ROOT)}:{b['line']}"
        assert b["lang"] in RUN | NOT_CODE, f"{where}: a block needs a language ({', '.join(sorted(RUN | NOT_CODE))})"
        if b["lang"] in NOT_CODE:
            if b["output"] is not None:
                assert printed is not None, f"{where}: an output block with no block run above it"
                problems = compare_output(b["code"], printed, b["output"]["rtol"], b["output"]["atol"])
                assert not problems, f"{where}: the block above prints otherwise:\n" + "\n".join(problems)
            else:
                assert not (ran and re.search(r"\d", b["code"]) and b["not_compared"] is None), (
                    f"{where}: a text block with numbers right after a block that runs: mark it "
                    "<!-- output (rtol=R, atol=A): REASON --> or <!-- not compared: REASON -->")
            ran = False
            continue
        ran = False
        if b["skip"]:
            continue
        if b["lang"] == "toml":
            tomllib.loads(b["code"])
            continue
        if b["lang"] == "python":
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                exec(compile(b["code"], where, "exec"), namespace)  # noqa: S102 - the docs' own examples
            printed = out.getvalue()
        else:
            res = subprocess.run(["bash", "-euo", "pipefail", "-c", b["code"]], cwd=tmp_path, env=env,
                                 capture_output=True, text=True, timeout=600)
            assert res.returncode == 0, f"{where}: exit {res.returncode}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
            printed = res.stdout
        ran = True


# --- figures ----------------------------------------------------------------------------------

FIGURE_PAGES = [*sorted((ROOT / "docs" / "results").glob("*.md")), *sorted((ROOT / "docs" / "theory").glob("*.md"))]
DATA = ROOT / "docs" / "results" / "data"
_SUPS = "⁰¹²³⁴⁵⁶⁷⁸⁹"
_SUP = str.maketrans(_SUPS + "⁻", "0123456789-")
#: a number in prose: not part of a name (k1, psi_1, -O2), a power (r^3, M^-1) or a version, but
#: ``x1.3`` and ``1.8x`` (factors); thousands separators, decimals, exponents, ``10⁶`` and ``2 × 10⁵``
FIGURE = re.compile(
    r"(?:(?<![\w.^/])|(?<=(?<!\w)[x×]))"
    r"(?P<int>\d{1,3}(?:,\d{3})+(?!\d)|\d+)(?P<frac>\.\d+)?(?P<exp>e[-+]?\d+)?"
    rf"(?:\s*[×x]\s*10(?P<pow>⁻?[{_SUPS}]+)|(?P<sup>⁻?[{_SUPS}]+))?"
    r"(?P<times>x(?!\w))?(?!\w|\.\d|-[A-Za-z])")
UNIT = re.compile(r"\s*(?:%|(?:ms|us|µs|μs|ns|s|min|minutes?|hours?|seconds?|N ?m|N·m|rad|mm|m|Hz|kHz|[kMG]B)"
                  r"(?!\w))")
_STOP = (r"(?:the|a|an|of|over|on|in|at|to|for|by|with|and|or|from|per|its|their|every|each|any|no|is|are"
         r"|was|be)\b")
#: an integer counting what was measured: "25 steps", "21 runs", "200 seeded random states"
COUNT = re.compile(rf"(?:\s+(?!{_STOP})[a-z][\w-]*){{0,2}}?\s+(?:steps?|sub-steps?|runs?|states?|samples?"
                   r"|holds?|seeds?|solves?|iterations?|repeats?|rounds?|violations?|fallbacks?|restarts?"
                   r"|instructions|arms)\b")
#: a number that names a part of a text, a standard or a release, not a quantity
NAMED = re.compile(r"(?:Sections?|Table|Fig\.|Figures?|Remark|Theorem|Proposition|Python|version|issue|ISO|eq\.|§)"
                   r"\s*$")
#: what is not prose: HTML comments, code spans, $math$, link targets, URLs (within a paragraph)
NOT_PROSE = re.compile(r"<!--(?:(?!\n\s*\n).)*?-->|(`+)(?:(?!\n\s*\n).)+?\1|\$[^$\n]+\$|\]\([^)]*\)"
                       r"|<https?://[^>]*>", re.S)
MARK = re.compile(r"<!-- (?P<kind>not measured|tested): (?P<what>.*?) -->")
READS = re.compile(r"^<!-- (?:results|record): (?P<name>[\w-]+)(?P<path>(?:\.[^\s.]+)*)(?: split=(?P<split>\S+))?"
                   r"(?: match=(?P<match>\S+))?(?: columns=\S+)? -->$", re.M)
_NUMBER = re.compile(r"(?<![\w.])\d[\d_]*(?:,\d{3})*(?:\.\d+)?(?:[eE][-+]?\d+)?")


def _prose(text: str) -> list[str]:
    """The page's lines with its fenced code blocks blanked (line numbers kept)."""
    lines = text.splitlines()
    out, i = list(lines), 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        j = i + 1
        while j < len(lines) and not re.match(rf"^ {{{len(m['indent'])}}}```\s*$", lines[j]):
            j += 1
        out[i:j + 1] = [""] * (min(j, len(lines) - 1) - i + 1)
        i = j + 1
    return out


def figures(line: str) -> list[tuple[str, float, float, str]]:
    """The figures of a line of prose: (as written, value, half a unit of its last digit, its unit or "");
    a count (an integer with no unit: "25 steps", "10,080") is matched exactly."""
    text = NOT_PROSE.sub(lambda m: " " * len(m[0]), line)
    found = []
    for m in FIGURE.finditer(text):
        rest, factor = text[m.end():], bool(m["times"]) or (m.start() > 0 and text[m.start() - 1] in "x×")
        if NAMED.search(text[:m.start()]):
            continue
        unit = UNIT.match(rest)
        if not (m["frac"] or m["exp"] or m["pow"] or m["sup"] or factor or "," in m["int"] or unit
                or COUNT.match(rest)):
            continue
        value = float(m["int"].replace(",", "") + (m["frac"] or "") + (m["exp"] or ""))
        digits, power = (len(m["frac"]) - 1 if m["frac"] else 0), (int(m["exp"][1:]) if m["exp"] else 0)
        if m["pow"]:
            power = int(m["pow"].translate(_SUP))
            value *= 10.0**power
        elif m["sup"]:
            value, digits, power = value ** int(m["sup"].translate(_SUP)), 0, 0
        unit = unit[0].strip() if unit else ""
        counted = not (m["frac"] or m["exp"] or m["pow"] or m["sup"] or factor or unit)
        found.append((m[0], value, 0.0 if counted else 0.5 * 10.0 ** (power - digits), unit))
    return found


def numbers(value) -> list[float]:
    """Every number in a record's value: its numbers, and those written in its keys and strings."""
    if isinstance(value, bool) or value is None:
        return []
    if isinstance(value, (int, float)):
        return [float(value)] if math.isfinite(value) else []
    if isinstance(value, str):
        return [float(s.replace("_", "").replace(",", "")) for s in _NUMBER.findall(value)]
    if isinstance(value, dict):
        return [x for k, v in value.items() for x in numbers(k) + numbers(v)]
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in numbers(v)]
    return []


TIME_UNITS = {"ms", "us", "µs", "μs", "ns", "s"}


def _matches(value: float, half: float, unit: str, known: list[float], exact: bool = False) -> bool:
    scales = (1.0, 100.0) if unit == "%" else (1.0,) if exact else (1.0, 1e3, 1e-3) if unit in TIME_UNITS else (1.0,)
    return any(abs(abs(v) * s - abs(value)) <= half * (1 + 1e-9) for v in known for s in scales)


def record_values(text: str, data: Path = DATA) -> tuple[list[str], list[float]]:
    """The records a page reads (its results and record markers) and every number they show."""
    names, known = [], []
    for m in READS.finditer(text):
        path = data / f"{m['name']}.json"
        assert path.is_file(), f"no record {path}"
        record = json.loads(path.read_text())
        value = record["results"]
        for key in filter(None, m["path"].split(".")):
            value = value[key]
        if m["split"]:  # the hook's rows: the flat keys "<row>_<column>" of the rows named
            value = {k: v for k, v in value.items() if k.startswith(tuple(f"{r}_" for r in m["split"].split(",")))}
        if m["match"]:  # the hook's rows: the table entries whose key matches
            value = {k: v for k, v in value.items() if isinstance(v, dict) and re.search(m["match"], k)}
        names.append(m["name"] + m["path"] + (f" match={m['match']}" if m["match"] else ""))
        known += numbers(value) + numbers(record["command"]) + numbers(record["wall_s"])
    return names, known


def unbacked_figures(text: str, where: str, data: Path = DATA, root: Path = ROOT) -> list[str]:
    """Each figure of a page that no record it reads shows, no test it names asserts, and no marker
    says is not a measurement: ``where:line: figure (why)``."""
    names, known = record_values(text, data)
    lines = _prose(text)
    scope: list[list[re.Match]] = [[] for _ in lines]
    for i, line in enumerate(lines):
        for m in MARK.finditer(line):
            assert m["what"].strip(), f"{where}:{i + 1}: {m[0]} says nothing"
            if line.strip() != m[0]:
                scope[i].append(m)
                continue
            a = b = i
            while a > 0 and lines[a - 1].strip():
                a -= 1
            while b + 1 < len(lines) and lines[b + 1].strip():
                b += 1
            for k in range(a, b + 1):
                scope[k].append(m)
    prose = NOT_PROSE.sub(lambda m: re.sub(r"[^\n]", " ", m[0]), "\n".join(lines)).split("\n")
    bad = []
    for i, line in enumerate(prose):
        if any(m["kind"] == "not measured" for m in scope[i]):
            continue
        tests = [p for m in scope[i] if m["kind"] == "tested" for p in m["what"].replace(",", " ").split()]
        asserted = []
        for p in tests:
            assert (root / p).is_file(), f"{where}:{i + 1}: no test file {p}"
            asserted += numbers((root / p).read_text())
        for figure, value, half, unit in figures(line):
            if tests and not _matches(value, half, unit, asserted, exact=True):
                bad.append(f"{where}:{i + 1}: {figure} (not a number of {', '.join(tests)})")
            elif not tests and not _matches(value, half, unit, known):
                bad.append(f"{where}:{i + 1}: {figure} (in no record the page reads: {', '.join(names) or 'none'})")
    return bad


def test_the_figure_check_reports_what_no_record_shows(tmp_path):
    (tmp_path / "bench.json").write_text(json.dumps({"command": "python examples/bench.py", "wall_s": 12.5,
                                                     "results": {"step": {"median_us": 4.799}, "runs": 10080}}))
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_x.py").write_text("RTOL = 1e-5\nfor i in range(10_000): pass\n")
    page = ("# Bench\n\n<!-- results: bench.step -->\n\nThe step takes 4.8 us (median), 0.0048 ms.\n"
            "It took 25 steps in 21 runs, at 3.7 us.\n\n"
            "Equation (15) of the 2-link arm, N = 20, k1 = 5, `dt = 0.01`, Section 3.1, mim-solvers 0.3.0.\n\n"
            "At 10,000 states to 1e-5. <!-- tested: tests/test_x.py -->\n"
            "At 10,000 states to 1e-6. <!-- tested: tests/test_x.py -->\n\n"
            "<!-- not measured: the benchmark's settings -->\n"
            "Runs of 30 s at 1 kHz, 0.5 N m.\n\n"
            "```text\nprinted 9.99 ms\n```\n")
    bad = unbacked_figures(page, "page.md", data=tmp_path, root=tmp_path)
    assert [b.split(" (")[0] for b in bad] == ["page.md:6: 25", "page.md:6: 21", "page.md:6: 3.7", "page.md:11: 1e-6"]
    # the record's other keys are not what the page's marker reads; a record marker reads them
    assert unbacked_figures("10,080 runs\n\n<!-- results: bench.step -->\n", "p", data=tmp_path)
    assert not unbacked_figures("10,080 runs\n\n<!-- record: bench -->\n", "p", data=tmp_path)
    line = "p99 6.1-6.3 ms, +-30 %, x1.52, 1.8x, 10⁶ steps, 2 × 10⁵ steps, M^-1, psi_1, 2n, 7-DOF, v0.3.0"
    assert [f[0] for f in figures(line)] == ["6.1", "6.3", "30", "1.52", "1.8x", "10⁶", "2 × 10⁵"]


@pytest.mark.parametrize("page", FIGURE_PAGES, ids=[str(p.relative_to(ROOT)) for p in FIGURE_PAGES])
def test_every_figure_of_the_page_is_recorded_tested_or_marked(page):
    bad = unbacked_figures(page.read_text(), str(page.relative_to(ROOT)))
    assert not bad, ("figures that no record shows: read them from a record (<!-- results: NAME -->, "
                     "python docs/record.py NAME -- COMMAND), name the test that asserts them "
                     "(<!-- tested: tests/FILE.py -->), mark them <!-- not measured: REASON -->, or say it "
                     "without the figure:\n" + "\n".join(bad))


def test_the_documentation_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs", reason="the [docs] extra (pip install -e '.[docs]'; [test] includes it)")
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_bytes()) <= 8000


def test_record_keeps_a_command_that_ends_as_expected_and_nothing_else(tmp_path, monkeypatch):
    """docs/record.py records a command that exits with the status --exit names (a failed check kept as
    evidence, with its status) and refuses any other status."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("record", ROOT / "docs" / "record.py")
    record = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(record)
    monkeypatch.setattr(record, "DATA", tmp_path)
    monkeypatch.setattr(record, "ROOT", tmp_path)
    failing = [sys.executable, "-c", "print('{\"valid\": false}'); raise SystemExit(1)"]
    with pytest.raises(SystemExit, match="exited 1 \\(expected 0\\); nothing recorded"):
        record.main(["probe", "--", *failing])
    assert not (tmp_path / "probe.json").exists()
    assert record.main(["probe", "--exit", "1", "--", *failing]) == 0
    kept = json.loads((tmp_path / "probe.json").read_text())
    assert kept["exit"] == 1 and kept["results"] == {"valid": False}
