"""A small cache of window solvers (their pseudo-inverses are the costly part of building a mode).

The pipeline builds a compensator again after every G28 or firmware travel, and the
robust and effort-bounded modes hold tens of window matrices: building them once per
distinct model set keeps that cheap.  Solvers are read-only once built, so streams may
share them.  Keys are the solver class and its arguments, arrays by content (a dataclass
by its fields' contents).  :func:`memo` caches any pure function's result the same way
(the robust model sets, the window matrices a ladder's rungs share).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections import OrderedDict
from typing import Any

import numpy as np

from .filtered import TruncatedImpulse

#: solvers kept (least recently used dropped first)
MAX_ENTRIES = 96

#: large intermediates kept (:func:`shared`: a robust window stack is tens of MB)
MAX_SHARED = 4

_CACHE: OrderedDict[tuple, Any] = OrderedDict()
_SHARED: OrderedDict[tuple, Any] = OrderedDict()


def _key(v: Any) -> Any:
    if isinstance(v, TruncatedImpulse):
        return ("imp", hashlib.sha1(np.ascontiguousarray(v.h, dtype=float).tobytes()).hexdigest(), v.delay, v.tolerance)
    if isinstance(v, np.ndarray):
        return ("arr", v.shape, hashlib.sha1(np.ascontiguousarray(v, dtype=float).tobytes()).hexdigest())
    if isinstance(v, (list, tuple)):
        return tuple(_key(x) for x in v)
    if isinstance(v, dict):
        return tuple(sorted((k, _key(x)) for k, x in v.items()))
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        # by content: a model dataclass compares by identity (eq=False) but two builds of one profile are equal
        return (type(v).__module__, type(v).__qualname__,
                tuple((f.name, _key(getattr(v, f.name))) for f in dataclasses.fields(v)))
    return v


def _lookup(key: tuple, make: Any, cache: OrderedDict = _CACHE, size: int | None = None) -> Any:
    hit = cache.get(key)
    if hit is not None:
        cache.move_to_end(key)
        return hit
    out = make()
    cache[key] = out
    while len(cache) > (MAX_ENTRIES if size is None else size):
        cache.popitem(last=False)
    return out


def solver(cls: type, *args: Any, **kwargs: Any) -> Any:
    """``cls(*args, **kwargs)``, or the equal solver built before."""
    return _lookup((cls.__module__, cls.__qualname__, _key(args), _key(kwargs)), lambda: cls(*args, **kwargs))


def memo(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` of a pure function, or the equal result computed before (treat it as read-only)."""
    return _lookup(("memo", fn.__module__, fn.__qualname__, _key(args), _key(kwargs)), lambda: fn(*args, **kwargs))


def shared(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """:func:`memo` for a large intermediate (the window stack and QR an effort ladder's rungs share),
    kept in a cache of its own of :data:`MAX_SHARED` entries."""
    return _lookup(("shared", fn.__module__, fn.__qualname__, _key(args), _key(kwargs)), lambda: fn(*args, **kwargs),
                   _SHARED, MAX_SHARED)
