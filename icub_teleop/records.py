"""Copy-with-changes for the frozen state records the systems replace
several times per tick (RetargetingState, SmootherState, PlannerState)."""

from __future__ import annotations

import dataclasses

_FIELD_NAMES: dict[type, frozenset] = {}


def fast_replace(obj, **changes):
    """dataclasses.replace(obj, **changes) for a dataclass with only init
    fields and no __post_init__, InitVar or cached property: a copy of obj's
    attribute dict with the changes, without replace's call of the generated
    __init__ with every field (on a per-tick path). Unknown names raise TypeError,
    as replace does."""
    cls = type(obj)
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = frozenset(f.name for f in dataclasses.fields(cls))
    if not names.issuperset(changes):
        raise TypeError(f"{cls.__name__} has no field(s) {sorted(set(changes) - names)}")
    new = object.__new__(cls)
    new.__dict__.update(obj.__dict__)
    new.__dict__.update(changes)
    return new


__all__ = ["fast_replace"]
