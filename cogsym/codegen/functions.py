"""Generate C for a model's Functions, and the content hash that names the build.

For model ``m`` the generated sources are

* ``m.c``, and ``m_part1.c``, ``m_part2.c``, ... for a large model: every Function of
  :class:`~cogsym.symbolic.model.Model` but its cold ones (``m_cold1.c``, ... split alike and
  compiled at :data:`COLD_OPTIMISATION`), each file through its own ``casadi.CodeGenerator``
  (symbols ``m_<function>``, internal helpers prefixed with the file's stem). A model of more than
  PART_INSTRUCTIONS instructions in all is split into that many parts (at most MAX_PARTS), the
  Functions dealt largest first to the part with the fewest instructions, so that the compiler
  runs on the parts in parallel (:mod:`cogsym.compile.builds`); the split depends on the model
  alone, never on the machine;
* ``m_flat.c``: for every Function ``F`` a flat entry point
  ``int F_flat(const double *in, double *out)`` that lays the inputs (in the
  Function's input order, each dense column-major) one after another in ``in``
  and the outputs likewise in ``out``, with ``arg``/``res``/``iw``/``w`` on the
  stack (no allocation, no globals, reentrant), plus ``int m_check_work(void)``
  that returns the number of Functions whose generated ``*_work`` sizes exceed
  the stack sizes compiled in (0 when all fit);
* the cffi ``cdef`` declaring those entry points.

The build hash is SHA-256 over these sources, the compiler identity and flags,
and the CasADi / cffi / Python versions. Nothing time- or path-dependent enters a
generated file, so the same model gives the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass

import casadi as cs
import cffi

from cogsym.codegen.step import (
    casadi_decls,
    generate_step,
    step_cdef,
    supports_fast_loop,
)
from cogsym.errors import BuildError
from cogsym.symbolic.model import Model

#: casadi_int stays the default ``long long`` (``casadi_int='int'`` breaks ``casadi.external``).
CODEGEN_OPTIONS = {"with_header": False, "verbose": False, "mex": False, "cpp": False, "main": False}
#: a model's Functions are split into one C file per this many instructions (a 7-joint arm's into
#: several, the 2-link arm's stay in one; tests/test_codegen.py prints the parts), at most
#: MAX_PARTS: gcc compiles a file on one core
PART_INSTRUCTIONS = 40_000
MAX_PARTS = 4


#: the compiler's optimisation of cold code: Functions no control step calls (``lie_<barrier>``, the
#: per-barrier Lie derivatives that tests and ``cogsym rows`` read, ``coriolis``, ``hold_margin``, which
#: the step evaluates as ``hold_input(hold_state(...), u)``, and ``hold_state``, whose z the step takes
#: from ``control``), in
#: ``m_cold<k>.c``; gcc compiles CasADi's straight-line code at -O0 in a fraction of its -O2 time
COLD_OPTIMISATION = "-O0"


def is_cold(short: str) -> bool:
    """Whether the model's Function ``short`` is cold code (see :data:`COLD_OPTIMISATION`)."""
    return short.startswith("lie_") or short in ("coriolis", "hold_margin", "hold_state")


def split_functions(fns: list[cs.Function]) -> list[list[cs.Function]]:
    """The Functions in ceil(total / PART_INSTRUCTIONS) parts (1 .. MAX_PARTS), each dealt, largest
    first (ties in the model's order), to the part with the fewest instructions so far; each part
    keeps the model's order."""
    sizes = [f.n_instructions() for f in fns]
    parts = max(1, min(MAX_PARTS, -(-sum(sizes) // PART_INSTRUCTIONS)))
    load, members = [0] * parts, [[] for _ in range(parts)]
    for i in sorted(range(len(fns)), key=lambda i: (-sizes[i], i)):
        k = min(range(parts), key=lambda k: (load[k], k))
        load[k] += sizes[i]
        members[k].append(i)
    return [[fns[i] for i in sorted(m)] for m in members if m]


@dataclass(frozen=True)
class Layout:
    """Offsets of a Function's inputs and outputs in its flat buffers."""

    name: str
    inputs: tuple[tuple[str, tuple[int, int], int], ...]  # (name, shape, offset)
    outputs: tuple[tuple[str, tuple[int, int], int], ...]
    n_in: int
    n_out: int

    @staticmethod
    def of(f: cs.Function) -> "Layout":
        def lay(names, shapes):
            off, rows = 0, []
            for nm, shp in zip(names, shapes):
                rows.append((nm, shp, off))
                off += shp[0] * shp[1]
            return tuple(rows), off

        ins, n_in = lay(f.name_in(), [f.size_in(i) for i in range(f.n_in())])
        outs, n_out = lay(f.name_out(), [f.size_out(i) for i in range(f.n_out())])
        return Layout(f.name(), ins, outs, n_in, n_out)


@dataclass(frozen=True)
class GeneratedSource:
    """Sources of one model's build; ``files`` maps file names to their text."""

    model: str
    files: dict[str, str]
    cdef: str
    preamble: str
    layouts: dict[str, Layout]
    hash: str

    @property
    def tag(self) -> str:
        """``<model>-<first 16 hex digits of the hash>``: the build's directory name."""
        return f"{self.model}-{self.hash[:16]}"

    @property
    def module_name(self) -> str:
        return f"_cogsym_{self.model}_{self.hash[:16]}"


def _flat_wrapper(f: cs.Function, layout: Layout) -> str:
    nm = f.name()
    sz = {"arg": max(f.sz_arg(), 1), "res": max(f.sz_res(), 1), "iw": max(f.sz_iw(), 1), "w": max(f.sz_w(), 1)}
    lines = [
        f"/* {nm}: inputs {', '.join(f'{n}{s}' for n, s, _ in layout.inputs)}; "
        f"outputs {', '.join(f'{n}{s}' for n, s, _ in layout.outputs)} */",
        f"#define {nm.upper()}_FLAT_SZ_ARG {sz['arg']}",
        f"#define {nm.upper()}_FLAT_SZ_RES {sz['res']}",
        f"#define {nm.upper()}_FLAT_SZ_IW {sz['iw']}",
        f"#define {nm.upper()}_FLAT_SZ_W {sz['w']}",
        f"int {nm}_flat(const double *in, double *out) {{",
        f"  const casadi_real *arg[{nm.upper()}_FLAT_SZ_ARG];",
        f"  casadi_real *res[{nm.upper()}_FLAT_SZ_RES];",
        f"  casadi_int iw[{nm.upper()}_FLAT_SZ_IW];",
        f"  casadi_real w[{nm.upper()}_FLAT_SZ_W];",
    ]
    lines += [f"  arg[{i}] = in + {off};" for i, (_, _, off) in enumerate(layout.inputs)]
    lines += [f"  res[{i}] = out + {off};" for i, (_, _, off) in enumerate(layout.outputs)]
    lines += [f"  return {nm}(arg, res, iw, w, 0);", "}", ""]
    return "\n".join(lines)


def _work_check(model: str, fns: list[cs.Function]) -> str:
    lines = [f"int {model}_check_work(void) {{", "  casadi_int a, r, i, w;", "  int bad = 0;"]
    for f in fns:
        N = f.name().upper()
        lines += [
            f"  if ({f.name()}_work(&a, &r, &i, &w)) return -1;",
            f"  bad += (a > {N}_FLAT_SZ_ARG) || (r > {N}_FLAT_SZ_RES) || (i > {N}_FLAT_SZ_IW) || (w > {N}_FLAT_SZ_W);",
        ]
    lines += ["  return bad;", "}", ""]
    return "\n".join(lines)


def content_hash(parts) -> str:
    """SHA-256 hex digest of the strings ``parts`` (NUL-separated): names every build."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(part.encode())
        digest.update(b"\0")
    return digest.hexdigest()


def generate(model: Model, toolchain_id: str) -> GeneratedSource:
    """Generate the C sources of ``model`` and hash them with ``toolchain_id``."""
    name = model.name
    fns = list(model.functions.values())
    hot = [f for short, f in model.functions.items() if not is_cold(short)]
    cold = [f for short, f in model.functions.items() if is_cold(short)]
    hot_parts = split_functions(hot)
    stems = [name if k == 0 else f"{name}_part{k}" for k in range(len(hot_parts))]
    files = {}
    for stem, part in [*zip(stems, hot_parts),
                       *((f"{name}_cold{k + 1}", p) for k, p in enumerate(split_functions(cold) if cold else []))]:
        # CasADi prefixes internal helpers with the file stem: the parts' helpers never clash
        cg = cs.CodeGenerator(f"{stem}.c", CODEGEN_OPTIONS)
        for f in part:
            cg.add(f)
        files[f"{stem}.c"] = cg.dump()
        if "#error" in files[f"{stem}.c"]:
            raise BuildError(f"CasADi could not generate every function of {name!r}: the C contains '#error'")

    layouts = {short: Layout.of(f) for short, f in model.functions.items()}
    decls = ["#ifndef casadi_real", "#define casadi_real double", "#endif",
             "#ifndef casadi_int", "#define casadi_int long long int", "#endif", casadi_decls(model)]
    body = [_flat_wrapper(f, layouts[short]) for short, f in model.functions.items()]
    flat_c = "\n".join(
        [f"/* Flat entry points of model {name}; generated by cogsym, do not edit. */", *decls, "", *body, _work_check(name, fns)]
    )
    flat_decls = [f"int {f.name()}_flat(const double *in, double *out);" for f in fns] + [f"int {name}_check_work(void);"]
    cdef = "\n".join(flat_decls)
    meta = json.dumps(model.meta(), sort_keys=True, indent=1, default=str)
    files |= {f"{name}_flat.c": flat_c, f"{name}.json": meta + "\n"}
    preamble = "\n".join(decls + flat_decls)
    if supports_fast_loop(model):
        files |= generate_step(model)
        cdef += "\n" + step_cdef(model)
        preamble = f'#include "{name}_step.h"\n' + "\n".join(flat_decls) + f"\nint {name}_bench_step(int reps, const double *in, double *out, {name}_work *work, double *ns);\n"

    digest = content_hash([
        toolchain_id,
        f"cold code {COLD_OPTIMISATION}",
        f"casadi {cs.__version__}",
        f"cffi {cffi.__version__}",
        f"python {sys.implementation.cache_tag}",
        cdef,
        *(f"{k}\n{v}" for k, v in sorted(files.items())),
    ])
    return GeneratedSource(
        model=name, files=files, cdef=cdef, preamble=preamble, layouts=layouts, hash=digest
    )
