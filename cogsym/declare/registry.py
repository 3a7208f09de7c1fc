"""The models that ``build.py`` regenerates: name -> function returning a :class:`ModelSpec`.

``paper_2link`` is the paper's study (Table 1); ``planar_3link`` is a 3-link arm
that keeps every part of cogsym honest about n != 2. To register another model,
add an entry whose function returns a :class:`~cogsym.model.ModelSpec`.
"""

from __future__ import annotations

from collections.abc import Callable

from cogsym.declare.params import Params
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
