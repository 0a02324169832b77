"""Folder listings read once per stream of a long recording.

A reader lists its folders (scans, images, masks, the box file, the time stamps) every time it
is called. :func:`icpnp.dataset.readers.stream.stream_frames` calls it once per chunk of a long
recording, so without a cache the listing work (and the box file's parsing) would grow with the
recording's length at every chunk: quadratic over the drive. Inside :func:`listing_cache` each
decorated function's result is kept by its arguments for the cache's lifetime (the files of a
recording being read are not expected to change under it); outside, nothing is cached.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

_CACHE: ContextVar[dict[tuple[object, ...], object] | None] = ContextVar(
    "icpnp_listing_cache", default=None
)


def _key(value: object) -> object:
    return tuple(value) if isinstance(value, list) else value


def cached_listing(fn: F) -> F:
    """Cache ``fn``'s result inside :func:`listing_cache` (a shallow copy is returned, so a
    caller that edits the dict it gets does not edit the cache). Errors are not cached."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        cache = _CACHE.get()
        if cache is None:
            return fn(*args, **kwargs)
        key = (
            fn.__module__,
            fn.__qualname__,
            tuple(_key(a) for a in args),
            tuple(sorted((k, _key(v)) for k, v in kwargs.items())),
        )
        try:
            hit = key in cache
        except TypeError:  # an argument that cannot be a key: not cached
            return fn(*args, **kwargs)
        if not hit:
            cache[key] = fn(*args, **kwargs)
        return copy.copy(cache[key])

    return wrapper  # type: ignore[return-value]


@contextmanager
def listing_cache(store: dict[tuple[object, ...], object] | None = None) -> Iterator[None]:
    """Listings made inside are made once (see the module docstring). ``store``: the cache to
    use, kept by the caller across uses (a stream's chunks); None: a new one for this use.
    Nested uses share the outer cache."""
    if _CACHE.get() is not None:
        yield
        return
    token = _CACHE.set({} if store is None else store)
    try:
        yield
    finally:
        _CACHE.reset(token)


__all__ = ["cached_listing", "listing_cache"]
