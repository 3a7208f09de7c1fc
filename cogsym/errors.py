"""The exceptions cogsym raises.

Every error subclasses :class:`CogsymError` and the built-in it behaves like, so
callers can catch either ``cogsym.errors.ParameterError`` or plain
``ValueError``. Messages say what was found, what was expected and how to fix it.
"""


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
