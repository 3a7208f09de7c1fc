"""The C compiler cogsym builds with, and its identity (which enters every build hash).

``cc -O2 -fPIC -fno-semantic-interposition -fno-math-errno -shared -std=gnu11``: no ``-ffast-math``
(generated solver code relies on inf and NaN). The two ``-fno-`` flags change no result: the first
lets the compiler inline a library's own global functions (CasADi's ``casadi_sq``, ``casadi_fmax``,
called through the PLT in a shared library without it), the second lets ``sqrt`` compile to one
instruction (no C code reads ``errno``). A missing compiler raises :class:`~cogsym.errors.CompilerNotFoundError`
naming the way out (install one, or the CasADi-interpreted backend).
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass, replace
from functools import lru_cache

from cogsym.errors import CompilerNotFoundError

CFLAGS = ("-O2", "-fPIC", "-fno-semantic-interposition", "-fno-math-errno", "-shared", "-std=gnu11")


@dataclass(frozen=True)
class Toolchain:
    """The C compiler used for builds; ``identity`` enters the build hash."""

    cc: str = "cc"
    cflags: tuple[str, ...] = CFLAGS

    def path(self) -> str:
        found = shutil.which(self.cc)
        if found is None:
            raise CompilerNotFoundError(
                f"no C compiler found: {self.cc!r} is not on PATH. Install one (Debian: apt-get install gcc) "
                "or use the CasADi-interpreted functions: --backend casadi on cogsym run, simulate and rows, "
                "backend='casadi' in load() (cogsym compare times the compiled step, so it needs the compiler)"
            )
        return found

    @property
    def identity(self) -> str:
        return _compiler_identity(self.cc) + " | " + " ".join(self.cflags)

    def at_optimisation(self, level: str) -> Toolchain:
        """The same compiler and flags with ``-O<level>`` (e.g. ``"1"``) in place of the -O flag."""
        return replace(self, cflags=(f"-O{level}", *(f for f in self.cflags if not f.startswith("-O"))))


@lru_cache(maxsize=8)
def _compiler_identity(cc: str) -> str:
    found = shutil.which(cc)
    if found is None:
        return f"{cc}: not found"
    out = subprocess.run([found, "--version"], capture_output=True, text=True, check=False)
    return out.stdout.splitlines()[0] if out.stdout else cc
