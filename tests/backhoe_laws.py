"""The backhoe's synthesized laws, shared by the test modules that need them (one synthesis each).

``backhoe_model(order)`` is ``models/backhoe_2dof.toml`` with ``order`` in its
``[control.locked]`` table (the file declares 4); ``backhoe_law(order)`` its
synthesized law. Both are cached for the whole test session: a synthesis takes
~20 s, and several modules check the same law (closed loop, certificate).
"""

import functools
from pathlib import Path

from bondgraph import load_model, loads_model
from synthesis import synthesize


@functools.cache
def backhoe_model(order: int = 4):
    """backhoe_2dof with ``order`` in its [control.locked] table."""
    path = Path(load_model("backhoe_2dof").source)
    text = path.read_text()
    assert text.count("\norder = 4\n") == 1
    if order == 4:
        return load_model("backhoe_2dof")
    return loads_model(text.replace("\norder = 4\n", f"\norder = {order}\n"), source=str(path))


@functools.cache
def backhoe_law(order: int = 4):
    """The synthesized law of :func:`backhoe_model` (``order``)."""
    return synthesize(backhoe_model(order))
