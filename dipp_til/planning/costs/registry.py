"""Term registry: name → term class, used by the CLI and checkpoint reload. The main API is a term list."""

from __future__ import annotations

from dipp_til.planning.costs.base import CostTerm

_REGISTRY: dict[str, type[CostTerm]] = {}


def register_term(cls: type[CostTerm]) -> type[CostTerm]:
    """Register a term class under `cls.name` (usable as a decorator). Raises on a duplicate name."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{cls.__name__} has no string `name`")
    if name in _REGISTRY and _REGISTRY[name] is not cls:
        raise ValueError(f"cost term {name!r} is already registered by {_REGISTRY[name].__name__}")
    _REGISTRY[name] = cls
    return cls


def get_term(name: str) -> CostTerm:
    """A new instance of the term registered as `name`; a miss lists the valid names."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown cost term {name!r}; valid names: {sorted(_REGISTRY)}")
    return _REGISTRY[name]()


def registered_names() -> list[str]:
    return sorted(_REGISTRY)
