"""The exceptions cogsym raises, and the exit codes of its commands.

Every error subclasses :class:`CogsymError` and the built-in it behaves like, so
callers can catch either ``cogsym.errors.ParameterError`` or plain
``ValueError``. Messages say what was found, what was expected and how to fix it.

Exit codes: 0 done; 1 done, and the result says no (a check that failed, an incomplete
campaign, a re-run that differs from its row); 2 bad input or a refused request
(:class:`CogsymError`); 3 the disk is full or lost a write (:class:`DiskFullError`,
:class:`StoreError`); 128 + N stopped by
signal N (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP: :mod:`cogsym.interrupts`).
"""

import errno

EXIT_BAD_INPUT, EXIT_DISK_FULL = 2, 3
#: the errors of a write that found no space: a full file system, or a full quota
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


class CogsymError(Exception):
    """Base class of every error raised by cogsym."""


class ParameterError(CogsymError, ValueError):
    """A parameter value, key or file is invalid (names the field and the rule)."""


class ModelError(CogsymError, ValueError):
    """A robot, system or model declaration is inconsistent."""


class BarrierError(ModelError):
    """A barrier declaration cannot be turned into a (robust) HOCBF row."""


class BuildError(CogsymError, RuntimeError):
    """Generating, compiling or loading C code failed."""


class CompilerNotFoundError(BuildError):
    """No C compiler was found; the CasADi-interpreted backend still works."""


class ControlError(CogsymError, RuntimeError):
    """A control step or a closed loop cannot go on (a state that became non-finite)."""


class ControlInputError(ControlError, ValueError):
    """A control step was given an input outside the model's domain or not finite (names it)."""


class DiskFullError(CogsymError, OSError):
    """A write found its file system full (names the path and the space it needed); nothing was
    half-written, and the command can be run again once space is freed."""


class StoreError(CogsymError, OSError):
    """A file read back after its write is not what was written (a failing disk or file system):
    a campaign's part, which is then moved aside and never counts as done."""


class UnguardedInputError(ControlError):
    """A strict :class:`~cogsym.control.fast.FastStep` step whose input carries no guarantee: the
    brake (FALLBACK), a relaxed hard row (HARD_RELAXED) or an unmet margin (MARGIN_UNMET). ``u`` is that input, ``status`` the step's
    status, so a caller that catches it may still apply it, knowingly."""

    def __init__(self, message: str, u, status):
        super().__init__(message)
        self.u, self.status = u, status


class MissingExtraError(CogsymError, ImportError):
    """A command needs an optional part of cogsym that is not installed (names the extra)."""


#: the distributions each optional extra brings (pyproject.toml's [project.optional-dependencies])
EXTRAS = {
    "campaign": ("dask", "distributed", "pyarrow"),
    "robots": ("adam-robotics", "mujoco", "example-robot-data", "trimesh", "pycollada"),
}


def require_extra(extra: str, what: str) -> None:
    """Raise :class:`MissingExtraError` unless every distribution of ``extra`` is installed; ``what``
    names the feature that needs it (a command, a plant)."""
    import importlib.metadata

    def installed(name: str) -> bool:
        try:
            importlib.metadata.distribution(name)
        except importlib.metadata.PackageNotFoundError:
            return False
        return True

    missing = [m for m in EXTRAS[extra] if not installed(m)]
    if missing:
        raise MissingExtraError(f"{what} needs the [{extra}] extra ({', '.join(missing)} not installed): "
                                f"pip install 'cogsym[{extra}]' (in a checkout: pip install -e '.[{extra}]')")
