"""A small least-recently-used cache: the one the solver backends keep their set-ups in.

A plain mapping with a size limit: :meth:`LruCache.get` marks an entry as recently used,
:meth:`LruCache.put` inserts (or replaces) one and drops the least recently used entry
beyond ``maxsize``. Not thread-safe (neither were the copies it replaces).
:func:`pattern_key` is the key of a set-up that depends only on a QP's sparsity pattern;
:func:`updated_or_fresh` reuses a cached set-up or makes (and caches) a new one.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator
from typing import Generic, TypeVar

from mhe_qp.errors import InvalidParameterError
from mhe_qp.qp import Qp

__all__ = ["LruCache", "pattern_key", "updated_or_fresh"]

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class LruCache(Generic[K, V]):
    """Mapping of at most ``maxsize`` entries, evicting the least recently used.

    Parameters
    ----------
    maxsize : int
        Largest number of entries kept (≥ 1).

    Examples
    --------
    >>> c = LruCache(2)
    >>> c.put("a", 1); c.put("b", 2); c.get("a"); c.put("c", 3)
    1
    >>> sorted(c)
    ['a', 'c']
    """

    def __init__(self, maxsize: int) -> None:
        if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 1:
            raise InvalidParameterError(f"maxsize must be an integer >= 1, got {maxsize!r}")
        self.maxsize = maxsize
        self._data: OrderedDict[K, V] = OrderedDict()

    def get(self, key: K, default: V | None = None) -> V | None:
        """The entry of ``key`` (now the most recently used), or ``default``."""
        try:
            value = self._data[key]
        except KeyError:
            return default
        self._data.move_to_end(key)
        return value

    def put(self, key: K, value: V) -> None:
        """Insert or replace ``key`` as the most recently used; evict beyond ``maxsize``."""
        self._data[key] = value
        self._data.move_to_end(key)
        while len(self._data) > self.maxsize:
            self._data.popitem(last=False)

    def discard(self, key: K) -> None:
        """Drop ``key`` if present (e.g. an entry left in an unknown state by a failure)."""
        self._data.pop(key, None)

    def clear(self) -> None:
        """Drop every entry."""
        self._data.clear()

    def __contains__(self, key: object) -> bool:
        return key in self._data

    def __len__(self) -> int:
        return len(self._data)

    def __iter__(self) -> Iterator[K]:
        """Keys from the least to the most recently used."""
        return iter(self._data)


def pattern_key(qp: Qp) -> tuple:
    """The sparsity pattern of ``qp``'s P and A as a hashable key.

    Parameters
    ----------
    qp : Qp
        Any QP; only the shapes and the CSC index arrays of P and A are read (stored zeros
        count as entries).

    Returns
    -------
    tuple
        ``(P.shape, P.indptr, P.indices, A.shape, A.indptr, A.indices)``, the arrays as bytes:
        equal for two QPs exactly when a set-up made for one serves the other's values.
    """
    P, A = qp.P, qp.A
    return (
        P.shape,
        P.indptr.tobytes(),
        P.indices.tobytes(),
        A.shape,
        A.indptr.tobytes(),
        A.indices.tobytes(),
    )


def updated_or_fresh(
    cache: LruCache[K, V], key: K, update: Callable[[V], None], fresh: Callable[[], V]
) -> tuple[V, bool]:
    """The cached entry of ``key`` loaded with new values, else a fresh one (then cached).

    Parameters
    ----------
    cache : LruCache
        The backend's set-ups.
    key : hashable
        What the set-up depends on (e.g. :func:`pattern_key` and the settings).
    update : callable
        Loads the new values into a cached entry in place; if it raises, the entry is in an
        unknown state: it is dropped and a fresh one made.
    fresh : callable
        Makes a new entry (an exception propagates and nothing is cached).

    Returns
    -------
    entry, cached : object, bool
        The entry and whether it was a cached one.
    """
    entry = cache.get(key)
    if entry is not None:
        try:
            update(entry)
            return entry, True
        except Exception:  # a failed update leaves the object in an unknown state
            cache.discard(key)
    entry = fresh()
    cache.put(key, entry)
    return entry, False
