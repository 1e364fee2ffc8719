"""A cheaper constructor for the frozen slots dataclasses the tick makes (issue 13).

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (its own
``__setattr__`` refuses), and a call with keywords maps them first: about 1.8 us for eight
fields, where setting the slots through their descriptors costs about 0.7 us. The tick makes
half a dozen such objects (measurements, the reference, the start status, the limited command,
the tick's result), so :func:`constructor` gives a class a positional constructor that builds
the same object that way: every field in the class's order, ``init=False`` fields at their
defaults. Only for classes that need nothing else from ``__init__`` (refused: no
``__post_init__``, no default factories of ``init=False`` fields, slots and frozen).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["constructor"]

_T = TypeVar("_T")


def constructor(cls: type[_T]) -> Callable[..., _T]:
    """``make(*fields)`` = ``cls(*fields)`` for a frozen slots dataclass ``cls`` (every
    ``init`` field, positionally, none left out: no defaults applied); ``init=False`` fields
    get their defaults. Raises TypeError for a class this cannot build the same way."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a frozen slots dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has a __post_init__: its constructor must run")
    names, fixed = [], []
    for f in dataclasses.fields(cls):
        if f.init:
            names.append(f.name)
        elif f.default is not dataclasses.MISSING:
            fixed.append((f.name, f.default))
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: an init=False field without a default")
    # the slots' descriptors, bound once; the function unrolled (as dataclasses writes its
    # __init__): one descriptor call per field, no loop
    env: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    lines = [f"def make({', '.join(names)}):", "    o = _new(_cls)"]
    if {"o", *env} & {*names, *(n for n, _ in fixed)}:
        raise TypeError(f"{cls.__name__}: a field name the constructor uses itself")
    for i, name in enumerate(names):
        env[f"_s{i}"] = cls.__dict__[name].__set__
        lines.append(f"    _s{i}(o, {name})")
    for i, (name, value) in enumerate(fixed):
        env[f"_f{i}"], env[f"_v{i}"] = cls.__dict__[name].__set__, value
        lines.append(f"    _f{i}(o, _v{i})")
    lines.append("    return o")
    exec("\n".join(lines), env)  # (code built from the class's own field names only)
    make = env["make"]
    make.__doc__ = f"{cls.__name__}({', '.join(names)}), built through the slots."
    return make
