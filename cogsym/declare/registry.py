"""The models that ``build.py`` regenerates: name -> function returning a :class:`ModelSpec`.

``paper_2link`` is the paper's study (Table 1); ``planar_3link`` is a 3-link arm
that keeps every part of cogsym honest about n != 2. To register another model,
add an entry whose function returns a :class:`~cogsym.declare.spec.ModelSpec`.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from pathlib import Path

from cogsym.declare.params import Params
from cogsym.errors import ModelError
from cogsym.declare.spec import ModelSpec, paper_spec


def paper_2link(params: Params | None = None) -> ModelSpec:
    """The paper's 2-link arm with barriers (12)-(14) and Table 1's values."""
    return paper_spec("paper_2link", params)


# ASSUMPTION (3-link arm only, not in the paper): link masses, lengths and an
# obstacle chosen so that the same barriers are meaningful for a longer chain.
PLANAR_3LINK = {
    "arm": {"masses_kg": [1.0, 0.7, 0.4], "lengths_m": [0.6, 0.5, 0.4]},
    "safety": {"obstacles_m": [[1.0, 0.6]], "d_safe_m": 0.2},
}


def planar_3link(params: Params | None = None) -> ModelSpec:
    """A 3-link planar arm with the paper's barriers (used to test n = 3)."""
    return paper_spec("planar_3link", Params.from_dict(PLANAR_3LINK, base=params))


MODELS: dict[str, Callable[..., ModelSpec]] = {"paper_2link": paper_2link, "planar_3link": planar_3link}
#: the model every command uses unless told otherwise: the paper's
DEFAULT_MODEL = "paper_2link"


def model_factory(name: str) -> Callable[..., ModelSpec]:
    """The factory of model ``name``: a registered name (:data:`MODELS`), or a user's own
    factory ``function(params) -> ModelSpec`` named ``package.module:function`` (an
    importable module) or ``path/to/file.py:function`` (a file, loaded without touching
    ``sys.path``)."""
    if ":" in name:
        module_name, _, attr = name.rpartition(":")
        try:
            if module_name.endswith(".py"):
                path = Path(module_name)
                spec = importlib.util.spec_from_file_location(f"cogsym_user_model_{path.stem}", path)
                if spec is None or not path.is_file():
                    raise ImportError(f"no file {path}")
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
            else:
                module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ModelError(f"--model {name}: cannot import {module_name!r} ({exc}); give package.module:function "
                             "for an importable module, or path/to/file.py:function") from None
        except Exception as exc:  # the user's module itself failed: say where, not a traceback of ours
            raise ModelError(f"--model {name}: importing {module_name!r} failed: {type(exc).__name__}: {exc}") from exc
        factory = getattr(module, attr, None)
        if not callable(factory):
            raise ModelError(f"--model {name}: {module_name!r} has no function {attr!r}")
        return factory
    try:
        return MODELS[name]
    except KeyError:
        raise ModelError(f"--model {name}: unknown model; registered models are {', '.join(MODELS)}, "
                         "or give package.module:function for your own") from None


def model_spec(name: str, params: Params | None = None) -> ModelSpec:
    """Model ``name`` (see :func:`model_factory`) declared from the base parameters ``params``;
    its own parameters (``spec.params``) are what every command then uses."""
    factory = model_factory(name)
    try:
        spec = factory(params)
    except (ModelError, ValueError):  # cogsym's own errors (a bad declaration) say what is wrong already
        raise
    except Exception as exc:
        raise ModelError(f"--model {name}: the factory raised {type(exc).__name__}: {exc}") from exc
    if not isinstance(spec, ModelSpec):
        raise ModelError(f"--model {name}: the factory returned {type(spec).__name__}, not a ModelSpec")
    return spec
