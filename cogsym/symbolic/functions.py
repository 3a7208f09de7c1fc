"""Named CasADi Functions: the one contract between the symbolic and the numeric side."""

from __future__ import annotations

import casadi as cs


def named_function(model: str, short: str, inputs: dict[str, cs.SX], outputs: dict[str, cs.SX], *,
                   cse: bool = False) -> cs.Function:
    """A named Function with dense outputs (so flat C buffers map one-to-one); ``cse`` merges
    common subexpressions (for large derived expressions such as the margins and their Jacobian)."""
    return cs.Function(
        f"{model}_{short}",
        list(inputs.values()),
        [cs.densify(e) for e in outputs.values()],
        list(inputs),
        list(outputs),
        {"cse": True} if cse else {},
    )
