"""Lumped (1-D) muscle laws: Feldman's λ model and Blemker's Hill-type curves, and their
parameter sets :class:`DLMParameters`, :class:`HillParameters`.

Everything else that carries one of these values (the FE materials, the model laws
:class:`~epcontrol.models.MuscleLaw`, :class:`~epcontrol.models.OOPLaw`, the tongue's law, the
protocols' configs) takes its field from them with :func:`parameter_field`, so a default lives
in one place; a body that means another value states it as its override, with the reason.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field

from . import hill, lambda_model
from .hill import HillParameters
from .lambda_model import DLMParameters

__all__ = ["DLMParameters", "HillParameters", "hill", "lambda_model", "parameter_field"]


def parameter_field(owner, name: str, *, default=dataclasses.MISSING, why: str = "", **metadata):
    """A dataclass field with the default, bounds and unit of ``owner``'s field ``name``.

    ``default`` overrides the value for a body that means another one; ``why`` (required
    then) is kept in the metadata.  ``metadata``: tighter bounds or a "doc" of the user's field
    (``gt``, ``le``, ...; added to the parameter's own)."""
    f = {g.name: g for g in dataclasses.fields(owner)}[name]
    meta = dict(f.metadata)
    meta.update(metadata)
    meta["source"] = f"{owner.__name__}.{name}"
    if default is not dataclasses.MISSING:
        if not why:
            raise TypeError(f"an override of {owner.__name__}.{name} needs its reason (why=...)")
        meta["override"] = why
    else:
        default = f.default
    return field(default=default, metadata=meta)
