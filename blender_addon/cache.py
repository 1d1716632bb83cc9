"""Caches keyed by inputs, so that only what changed is recomputed.

* LTM files and their level-of-detail pyramids: by absolute path, size and modification time
  (an edited file is reloaded and its pyramid rebuilt).
* Environments (HDRI files, their box-filtered levels) and panoramas of procedural worlds: by
  file version, or by the evaluated world's fingerprint, size and samples.
* Light planes: by the environment's key and the lookup's inputs (window matrix, field of view,
  samples, Mapping transform).
* Relit images: by the LTM's key, a hash of the light plane's bytes, the pyramid level and the
  colour settings — so a frame whose sky did not change (a static world, an unchanged window)
  costs a hash, and a camera move re-relights only when it changes the level.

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
    """A small thread-safe least-recently-used map with hit/miss counters, bounded by a number of
    entries and, when ``max_bytes`` is given, by the bytes of the arrays it holds (a 1-megapixel
    window's relit RGBA frame is 16 MB: 64 of them would be a gigabyte)."""

    def __init__(self, capacity: int, max_bytes: int = 0):
        self.capacity = int(capacity)
        self.max_bytes = int(max_bytes)
        self._data: "OrderedDict[Hashable, Any]" = OrderedDict()
        self._lock = threading.Lock()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    @staticmethod
    def _size(value: Any) -> int:
        return int(value.nbytes) if isinstance(value, np.ndarray) else 0

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                self.hits += 1
                return self._data[key]
            self.misses += 1
        value = make()
        with self._lock:
            if key in self._data:
                self._bytes -= self._size(self._data[key])
            self._data[key] = value
            self._bytes += self._size(value)
            self._data.move_to_end(key)
            while len(self._data) > self.capacity or (self.max_bytes and self._bytes > self.max_bytes
                                                      and len(self._data) > 1):
                self._bytes -= self._size(self._data.popitem(last=False)[1])
        return value

    def clear(self) -> None:
        with self._lock:
            self._data.clear()
            self._bytes = 0
            self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._data)


ltms = Lru(8)
panoramas = Lru(16)
lights = Lru(256, max_bytes=256 << 20)
relit = Lru(64, max_bytes=512 << 20)


def clear() -> None:
    for c in (ltms, panoramas, lights, relit):
        c.clear()


def file_key(path: str) -> Tuple[str, int, int]:
    """(absolute path, size, mtime in ns) of an existing file; raises FileNotFoundError otherwise."""
    p = os.path.abspath(path)
    st = os.stat(p)
    return p, int(st.st_size), int(st.st_mtime_ns)


class LoadedLtm:
    """An LTM file as the node uses it: its level-of-detail pyramid (``vitrail.lod_pyramid``,
    level 0 the file's LTM; built once per version of the file), each level's transmittance
    (the level relit by a white sky, averaged over channels: its rows' masses) and, per level
    relit so far, a ``vitrail.PreparedRelighter`` (the per-frame fastest layout; built on the
    level's first relight, kept across frames, dropped with this object when the file changes)."""

    def __init__(self, ltm):
        import vitrail

        self.color_space = ltm.color_space
        # The pyramid holds its own copy of level 0: keep only the pyramid (the file's Ltm is dropped).
        self.pyramid = vitrail.lod_pyramid(ltm)
        self.ltm = self.pyramid.level(0)
        self.alphas = []
        for k in range(len(self.pyramid)):
            w_l, h_l = self.pyramid.level(k).geometry.light_size
            white = np.ones((h_l, w_l, 1), np.float32)
            self.alphas.append(np.ascontiguousarray(self.pyramid.relight(white, k).mean(axis=-1), dtype=np.float32))
        self._relighters = {}
        self._outputs = {}

    def relighter(self, level: int, precision: str = "float16"):
        """The prepared relighter of ``level`` at ``precision`` (made on first use)."""
        r = self._relighters.get((level, precision))
        if r is None:
            import vitrail

            r = vitrail.PreparedRelighter(self.pyramid.level(level), precision=precision)
            self._relighters[(level, precision)] = r
        return r

    def pixels(self, level: int) -> int:
        w, h = self.pyramid.level(level).geometry.camera_size
        return int(w) * int(h)

    def relight(self, light: np.ndarray, level: int, precision: str = "float16", reuse: bool = False) -> np.ndarray:
        """Level ``level`` relit by ``light`` (at level 0's light size, or at the level's):
        "float16" weights (relative error <= 2^-11 of T l, the fast default) or "float32" (exact).
        ``reuse``: into this level's one output buffer (overwritten by the next call)."""
        import vitrail

        ltm = self.pyramid.level(level)
        g = ltm.geometry
        if level > 0 and tuple(light.shape[1::-1]) != tuple(g.light_size):
            light = vitrail.pool_light(light, level)
        relighter = self.relighter(level, precision)
        if not reuse:
            return relighter.relight(light)
        w, h = g.camera_size
        out = self._outputs.get(level)
        if out is None:
            out = self._outputs[level] = np.empty((int(h), int(w), int(ltm.channels)), np.float32)
        return relighter.relight(light, out)

    @property
    def nbytes(self) -> int:
        """Bytes of every level's coefficients (``LodPyramid.nbytes``) and prepared layouts."""
        return int(self.pyramid.nbytes) + sum(int(r.nbytes) for r in self._relighters.values())


def load_ltm(path: str):
    """The LTM in ``path`` with its pyramid, loaded once per version of the file; ``(key, LoadedLtm)``.

    Raises FileNotFoundError for a missing file, vitrail.FormatError / OSError for a bad one and
    TypeError for a dictionary file.
    """
    import vitrail

    key = file_key(path)

    def _load():
        obj = vitrail.load(key[0])
        if not isinstance(obj, vitrail.Ltm):
            raise TypeError(f"{key[0]}: a {type(obj).__name__} file, not a light transport matrix")
        return LoadedLtm(obj)

    return key, ltms.get(key, _load)


def array_key(array: np.ndarray) -> str:
    """A content hash of an array (shape, dtype and bytes)."""
    a = np.ascontiguousarray(array)
    h = hashlib.sha1(f"{a.shape}{a.dtype}".encode())
    h.update(a.data)
    return h.hexdigest()
