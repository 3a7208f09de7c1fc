"""mkdocs hooks of cogsym's documentation (``hooks:`` in mkdocs.yml).

* ``assumptions.md``: the marker line ``<!-- assumptions -->`` is replaced by the list of the
  code's ``# ASSUMPTION`` comment blocks (every ``cogsym/**/*.py``; a block is the consecutive
  ``#`` comment lines from the one that starts ``# ASSUMPTION``), each with its file and line, so
  the page always says what the code says.
* ``changelog.md``: the marker line ``<!-- changelog -->`` is replaced by the repository's
  ``CHANGELOG.md``.
* ``api.md``: every public name of ``cogsym._API`` must have its ``::: module.name`` block;
  a missing one is a warning (an error under ``mkdocs build --strict``).
* any page: a marker line ``<!-- results: NAME[.key.key] [split=r1,r2] [match=REGEX] [columns=a,b] -->``
  is replaced by a table
  of the record ``docs/results/data/NAME.json`` (written by ``python docs/record.py NAME -- CMD``),
  or of the part of its results that the keys select (``split``: flat keys ``<row>_<column>``
  become one row per prefix; ``match``: only the entries whose key matches), after a line naming the command that produced it and the machine
  it ran on. A missing record or key is an error.
* the other comment markers, ``<!-- record: NAME[.key] -->``, ``<!-- tested: tests/FILE.py -->``,
  ``<!-- not measured: REASON -->`` and ``<!-- output (rtol=R, atol=A): REASON -->``, render as
  nothing: ``tests/test_docs.py`` reads them (every figure of the results and theory pages comes
  from a record, a test, or says it is not a measurement; a block's shown output is what it prints).
"""

from __future__ import annotations

import importlib
import json
import logging
import re
import sys
from pathlib import Path

from mkdocs.exceptions import PluginError

log = logging.getLogger("mkdocs.plugins.cogsym_docs")

ASSUMPTIONS_MARKER = "<!-- assumptions -->"
CHANGELOG_MARKER = "<!-- changelog -->"
RESULTS_MARKER = re.compile(r"^<!-- results: (?P<name>[\w-]+)(?P<path>(?:\.[^\s.]+)*)(?: split=(?P<split>\S+))?"
                            r"(?: match=(?P<match>\S+))?(?: columns=(?P<cols>\S+))? -->$", re.M)

_COMMENT = re.compile(r"^\s*#")
_START = re.compile(r"^\s*# ASSUMPTION\b")
_NAME = re.compile(r"^\s*([A-Za-z_]\w*)\s*(?::|=)")
_CLASS = re.compile(r"^class\s+(\w+)")
_SECTION = re.compile(r"^\s+_section\s*=\s*[\"'](\w+)[\"']")


def _root(config) -> Path:
    return Path(config["config_file_path"]).resolve().parent


def _escape(text: str) -> str:
    """Markdown-escape a comment's text outside its `code spans` (so that ``<limit>``,
    ``[a, b](c)`` or ``*`` in a comment stay text)."""
    parts = re.split(r"(`[^`]*`)", text)
    out = []
    for i, part in enumerate(parts):
        if i % 2:  # a code span: as it is
            out.append(part)
            continue
        part = part.replace("\\", "\\\\").replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
        out.append(re.sub(r"([*_\[\]#|])", r"\\\1", part))
    return "".join(out)


def _owner(lines: list[str], start: int, block_end: int) -> str | None:
    """What the comment block at lines[start] describes: ``section.field`` for a field of a
    parameter section (a class with ``_section``), else the name the next statement binds."""
    for line in lines[block_end:]:
        if line.strip() and not _COMMENT.match(line):
            m = _NAME.match(line)
            name = m.group(1) if m else None
            break
    else:
        return None
    if name is None or not lines[start].startswith((" ", "\t")):
        return name
    for i in range(start - 1, -1, -1):
        if _CLASS.match(lines[i]):
            for line in lines[i:start]:
                s = _SECTION.match(line)
                if s:
                    return f"{s.group(1)}.{name}"
            return f"{_CLASS.match(lines[i]).group(1)}.{name}"
    return name


def assumption_blocks(root: Path) -> list[dict]:
    """Every ``# ASSUMPTION`` comment block of ``root/cogsym/**/*.py``: file (relative to
    root), line (1-based), what it describes and its text."""
    found = []
    for path in sorted((root / "cogsym").rglob("*.py")):
        lines = path.read_text(encoding="utf-8").splitlines()
        i = 0
        while i < len(lines):
            if not _START.match(lines[i]):
                i += 1
                continue
            j = i
            while j < len(lines) and _COMMENT.match(lines[j]):
                j += 1
            text = ""
            for line in lines[i:j]:
                part = re.sub(r"^\s*#\s?", "", line).strip()
                # a dotted name broken across two lines ("cogsym.symbolic." + "margins") stays one word
                glue = "" if re.search(r"\w\.\w+\.$", text) and re.match(r"[a-z_]", part) else " "
                text = (text + glue + part).strip()
            text = re.sub(r"^ASSUMPTION\s*(?:\(([^)]*)\))?\s*:?\s*", lambda m: f"{m[1]}: " if m[1] else "", text)
            found.append({"file": path.relative_to(root).as_posix(), "line": i + 1,
                          "owner": _owner(lines, i, j), "text": text})
            i = j
    return found


def assumptions_markdown(root: Path) -> str:
    blocks = assumption_blocks(root)
    if not blocks:
        raise PluginError(f"docs/hooks.py: no '# ASSUMPTION' comment found under {root / 'cogsym'}")
    files = len({b["file"] for b in blocks})
    out = [f"{len(blocks)} assumptions in {files} files, read from the code when this site was built.", ""]
    for b in blocks:
        owner = f"**`{b['owner']}`** " if b["owner"] else ""
        text = b["text"][:1].upper() + b["text"][1:]
        out.append(f"- {owner}(`{b['file']}`, line {b['line']}): {_escape(text)}")
    return "\n".join(out) + "\n"


def _public_targets() -> dict[str, str]:
    """``cogsym._API`` as public name -> ``module.attribute``."""
    module = importlib.import_module("cogsym")
    return {name: f"{mod}.{attr}" for name, (mod, attr) in module._API.items()}


def _check_api(markdown: str, root: Path) -> None:
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    documented = set(re.findall(r"^:::\s+([\w.]+)", markdown, flags=re.M))
    for name, target in sorted(_public_targets().items()):
        if target not in documented:
            log.warning(f"api.md: public name cogsym.{name} ({target}) has no '::: {target}' block")


def _cell(v) -> str:
    """A record's value in a table cell: numbers and booleans as every cogsym table writes them
    (:func:`cogsym.study.tables.cell`), lists and tables inline, text Markdown-escaped."""
    from cogsym.study.tables import cell

    if isinstance(v, (list, tuple)):
        return ", ".join(_cell(x) for x in v)
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_cell(x)}" for k, x in v.items())
    if isinstance(v, str):
        return _escape(v).replace("\n", " ")
    return cell(v)


def results_table(value, columns: list[str] | None = None) -> str:
    """A Markdown table of a record's value: a mapping of scalars as key | value rows; a mapping
    or list of mappings as one row each (the columns: ``columns``, else every key met)."""
    if isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
        rows = [{"": k, **v} for k, v in value.items()]
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        rows = list(value)
    elif isinstance(value, dict):
        rows = [{"": k, "value": v} for k, v in value.items() if not columns or k in columns]
        columns = None
    else:
        return _cell(value)
    cols = columns or list(dict.fromkeys(k for r in rows for k in r))
    if rows and "" in rows[0] and "" not in cols:
        cols = ["", *cols]
    out = ["| " + " | ".join(c.replace("_", " ") for c in cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(_cell(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(out)


def _results(markdown: str, root: Path, page: str) -> str:
    told: set[str] = set()

    def one(m: re.Match) -> str:
        name = m["name"]
        path = root / "docs" / "results" / "data" / f"{name}.json"
        if not path.is_file():
            raise PluginError(f"{page}: no record {path.relative_to(root)}: python docs/record.py {name} -- COMMAND")
        record = json.loads(path.read_text(encoding="utf-8"))
        value = record["results"]
        for key in filter(None, m["path"].split(".")):
            if not isinstance(value, dict) or key not in value:
                raise PluginError(f"{page}: record {name} has no key {key!r} (in {m['path']})")
            value = value[key]
        if m["split"]:  # flat keys "<row>_<column>" (a benchmark's per-model numbers): one row per prefix
            value = {row: {k[len(row) + 1:]: v for k, v in value.items() if k.startswith(row + "_")}
                     for row in m["split"].split(",")}
        if m["match"]:  # the rows (entries that are tables) whose key matches the regular expression
            value = {k: v for k, v in value.items() if isinstance(v, dict) and re.search(m["match"], k)}
            if not value:
                raise PluginError(f"{page}: record {name}{m['path']} has no table entry matching {m['match']!r}")
        table = results_table(value, m["cols"].split(",") if m["cols"] else None)
        if name in told:
            return table
        told.add(name)
        mach = record["machine"]
        return (f"*Produced by `{record['command']}` ({record['wall_s']:g} s; cogsym {mach['cogsym']}, "
                f"Python {mach['python']}, {mach['cpus']} CPUs, {record['recorded']}).*\n\n{table}")

    return RESULTS_MARKER.sub(one, markdown)


def on_page_markdown(markdown: str, page, config, files) -> str:
    src = page.file.src_uri
    root = _root(config)
    markdown = _results(markdown, root, src)
    if src == "assumptions.md":
        if ASSUMPTIONS_MARKER not in markdown:
            raise PluginError(f"docs/assumptions.md has no marker line {ASSUMPTIONS_MARKER}")
        return markdown.replace(ASSUMPTIONS_MARKER, assumptions_markdown(root), 1)
    if src == "changelog.md":
        if CHANGELOG_MARKER not in markdown:
            raise PluginError(f"docs/changelog.md has no marker line {CHANGELOG_MARKER}")
        return markdown.replace(CHANGELOG_MARKER, (root / "CHANGELOG.md").read_text(encoding="utf-8"), 1)
    if src == "api.md":
        _check_api(markdown, root)
    return markdown
