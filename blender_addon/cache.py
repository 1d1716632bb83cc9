"""Caches keyed by inputs, so that only what changed is recomputed.

* LTM files: by absolute path, size and modification time (an edited file is reloaded).
* Environments (HDRI files, their box-filtered levels) and panoramas of procedural worlds: by
  file version, or by the evaluated world's fingerprint, size and samples.
* Light planes: by the environment's key and the lookup's inputs (window matrix, field of view,
  samples, Mapping transform).
* Relit images: by the LTM's key, a hash of the light plane's bytes and the output settings —
  so a frame whose sky did not change (a static world, an unchanged window) costs a hash.

Everything is in memory and bounded (least recently used entries go first); ``clear()`` empties
it all (unregistration, file load).
"""
from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict
from typing import Any, Callable, Hashable, Tuple

import numpy as np


class Lru:
    """A small thread-safe least-recently-used map with hit/miss counters."""

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self._data: "OrderedDict[Hashable, Any]" = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                self.hits += 1
                return self._data[key]
            self.misses += 1
        value = make()
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > self.capacity:
                self._data.popitem(last=False)
        return value

    def clear(self) -> None:
        with self._lock:
            self._data.clear()
            self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._data)


ltms = Lru(8)
panoramas = Lru(16)
lights = Lru(256)
relit = Lru(64)


def clear() -> None:
    for c in (ltms, panoramas, lights, relit):
        c.clear()


def file_key(path: str) -> Tuple[str, int, int]:
    """(absolute path, size, mtime in ns) of an existing file; raises FileNotFoundError otherwise."""
    p = os.path.abspath(path)
    st = os.stat(p)
    return p, int(st.st_size), int(st.st_mtime_ns)


def load_ltm(path: str):
    """The LTM in ``path``, loaded once per version of the file; ``(key, ltm)``.

    Raises FileNotFoundError for a missing file, vitrail.FormatError / OSError for a bad one and
    TypeError for a dictionary file.
    """
    import vitrail

    key = file_key(path)

    def _load():
        obj = vitrail.load(key[0])
        if not isinstance(obj, vitrail.Ltm):
            raise TypeError(f"{key[0]}: a {type(obj).__name__} file, not a light transport matrix")
        white = np.ones((obj.geometry.light_size[1], obj.geometry.light_size[0], 1), np.float32)
        transmittance = obj.relight(white).mean(axis=-1)  # row masses: the window's alpha
        return obj, np.ascontiguousarray(transmittance, dtype=np.float32)

    return key, ltms.get(key, _load)


def array_key(array: np.ndarray) -> str:
    """A content hash of an array (shape, dtype and bytes)."""
    a = np.ascontiguousarray(array)
    h = hashlib.sha1(f"{a.shape}{a.dtype}".encode())
    h.update(a.data)
    return h.hexdigest()
