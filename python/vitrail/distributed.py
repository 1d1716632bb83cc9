"""Tiled recovery on Dask distributed: one task per tile, the file written by the client.

``vitrail.recover_tiled(..., client=dask.distributed.Client(...))`` runs here. The client opens
the job as its *owner* (``TiledJob(role="owner")``: arguments checked, the scratch directory
locked, the job descriptor written); every task opens the same job as a *worker* on its own
machine — it reopens the inputs from a recipe (a capture manifest's path, a ``.npy`` file, a
scattered array, or any picklable stack source), refuses unless the job descriptor in the
scratch directory is exactly its own, reads only its tile's regions, solves the tile and writes
its checksummed scratch file atomically. The client then streams the LTM file from the tiles,
exactly as a local run does, so the file is byte-identical to ``recover_tiled`` without a client.

Requirements and behaviour:

- **Shared storage.** The scratch directory (``<output>.partial`` by default), the output's
  folder and the inputs must be on a file system every worker and the client see under the same
  paths (NFS, Lustre, a cluster's home or project space).
- **Failures.** A worker that dies (SIGKILL, out of memory, a lost machine) has its task rerun
  elsewhere by the scheduler; a tile is written under its final name only when complete, and a
  tile computed twice is the same bytes. A client that dies leaves the finished tiles: the same
  command again resumes. A task that fails raises an error naming the tile, its camera region,
  the worker and the cause (the file, for unreadable input).
- **Cancelling.** Ctrl-C or a ``progress`` callback returning False cancels the pending tasks
  and raises ``vitrail.Cancelled``; finished tiles stay for a resume.
- **Threads.** Each task solves with ``threads`` threads; 0 shares the worker machine's cores
  among the worker's task slots (``cpu_count // nthreads``).
"""
from __future__ import annotations

import copyreg
import hashlib
import os
import tempfile
import time
import uuid
import weakref
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

import numpy as np

from . import _vitrail

__all__ = ["NpyStackSource", "connect", "recover_tiled_distributed"]


# ----------------------------------------------------------------------------------------------
# Inputs a worker can reopen

class NpyStackSource:
    """A stack in a ``.npy`` file ``(P, H, W, C)``, memory-mapped and read region by region.

    Picklable by its path, so a Dask worker opens the file itself instead of receiving its bytes.
    """

    def __init__(self, path):
        self.path = os.path.abspath(os.fspath(path))
        self._array = None
        a = self.array
        if a.ndim != 4:
            raise ValueError(f"{self.path}: expected a stack of shape (P, H, W, C), got {a.shape}")
        self.frames, self.channels = int(a.shape[0]), int(a.shape[3])
        self.size = (int(a.shape[2]), int(a.shape[1]))

    @property
    def array(self) -> np.ndarray:
        if self._array is None:
            self._array = np.load(self.path, mmap_mode="r")
        return self._array

    def read(self, frame, x, y, width, height):
        a, (W, H) = self.array, self.size
        out = np.zeros((height, width, self.channels), np.float32)
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + width, W), min(y + height, H)
        if x1 > x0 and y1 > y0:
            out[y0 - y:y1 - y, x0 - x:x1 - x] = a[frame, y0:y1, x0:x1]
        return out

    def describe(self, frame):
        return f"{self.path}[{frame}]"

    def __getstate__(self):
        return {"path": self.path}

    def __setstate__(self, state):
        self.__init__(state["path"])


# Sources of capture manifests remember where they came from, so that a worker can reopen them
# (Manifest.source registers them; a bound C++ source cannot be pickled).
_MANIFEST_SOURCES: "weakref.WeakKeyDictionary[Any, tuple]" = weakref.WeakKeyDictionary()


def remember_manifest_source(source, manifest_path: str, side: str) -> None:
    if manifest_path:  # a manifest never saved has no file a worker could read
        _MANIFEST_SOURCES[source] = (os.path.abspath(manifest_path), side)


@dataclass(frozen=True)
class _ManifestRecipe:
    path: str
    side: str

    def open(self):
        from .capture import load_manifest
        return load_manifest(self.path, check=False).source(self.side)


@dataclass
class _Input:
    """How a worker gets one stack: `recipe` (reopened there), or `data` (a Future of an array or
    a picklable source object, resolved by Dask before the task runs)."""
    what: str
    recipe: Optional[_ManifestRecipe] = None


def _input_for(source, what: str, client):
    """(description, task argument) for one stack."""
    if isinstance(source, _vitrail.StackSource):
        recipe = _MANIFEST_SOURCES.get(source)
        if recipe is None:
            raise TypeError(f"recover_tiled(client=...): the {what} are a {type(source).__name__} that Dask workers "
                            f"cannot reopen; give the stacks of a capture manifest saved to a file "
                            f"(vitrail.load_manifest(path).{what}), "
                            f"a NumPy array, a vitrail.distributed.NpyStackSource, or a picklable object with "
                            f"frames, size, channels and read()")
        return _Input(what, recipe=_ManifestRecipe(*recipe)), None
    if isinstance(source, (np.ndarray, list)):
        array = np.ascontiguousarray(source, dtype=np.float32)
        return _Input(what), client.scatter(array, broadcast=True, hash=True)
    return _Input(what), client.scatter(source, broadcast=True, hash=False)


def _open_input(spec: _Input, data):
    return spec.recipe.open() if spec.recipe is not None else data


# Dictionaries travel to workers in their own file format (exact atoms and metadata: the job
# descriptor hashes both).
def _dictionary_from_bytes(data: bytes):
    with tempfile.TemporaryDirectory(prefix="vitrail-dict-") as d:
        path = os.path.join(d, "dictionary.vdict")
        with open(path, "wb") as f:
            f.write(data)
        return _vitrail.load_dictionary(path)


def _reduce_dictionary(D):
    with tempfile.TemporaryDirectory(prefix="vitrail-dict-") as d:
        path = os.path.join(d, "dictionary.vdict")
        _vitrail.save_dictionary(D, path)
        with open(path, "rb") as f:
            return _dictionary_from_bytes, (f.read(),)


copyreg.pickle(_vitrail.Dictionary, _reduce_dictionary)


# ----------------------------------------------------------------------------------------------
# The task

@dataclass
class _JobSpec:
    key: str
    geometry: Any
    output: str
    options: Dict[str, Any] = field(default_factory=dict)
    observations: Optional[_Input] = None
    illuminations: Optional[_Input] = None


_WORKER_JOBS: Dict[str, Any] = {}  # per worker process: job key -> TiledJob (its descriptor read once)


def _worker_job(spec: _JobSpec, obs_data, ill_data, threads: int):
    job = _WORKER_JOBS.get(spec.key)
    if job is None:
        obs = _open_input(spec.observations, obs_data)
        ill = _open_input(spec.illuminations, ill_data)
        job = _vitrail.TiledJob(obs, ill, spec.geometry, spec.output, role="worker", threads=threads, **spec.options)
        while len(_WORKER_JOBS) >= 2:  # a worker serves one job at a time in practice
            _WORKER_JOBS.pop(next(iter(_WORKER_JOBS))).close()
        _WORKER_JOBS[spec.key] = job
    return job


def _task_threads(requested: int) -> int:
    if requested > 0:
        return requested
    try:
        from distributed import get_worker
        slots = max(1, int(get_worker().state.nthreads))
    except (ImportError, ValueError, AttributeError):
        slots = 1
    return max(1, (os.cpu_count() or 1) // slots)


def _compute_tile(spec: _JobSpec, obs_data, ill_data, pass_: str, tile: int, region, bounds, threads: int):
    """One tile of one pass, on a worker; idempotent (a finished tile is not computed again)."""
    try:
        from distributed import get_worker
        where = get_worker().address
    except (ImportError, ValueError):
        where = f"process {os.getpid()}"
    start = time.perf_counter()
    try:
        job = _worker_job(spec, obs_data, ill_data, _task_threads(threads))
        if bounds is not None:
            job.set_mu_bounds(list(bounds))
        computed = not job.is_finished(pass_, tile)
        if computed:
            job.compute_tile(pass_, tile)
    except Exception as exc:  # noqa: BLE001 - re-raised with where it happened
        x, y, w, h = region
        message = f"{pass_} pass, tile {tile} (camera x={x}, y={y}, {w}x{h}), on worker {where}: {exc}"
        if isinstance(exc, OSError):
            raise OSError(message) from None
        if isinstance(exc, ValueError):
            raise ValueError(message) from None
        raise RuntimeError(message) from None
    return {"tile": tile, "computed": computed, "seconds": time.perf_counter() - start, "worker": where}


# ----------------------------------------------------------------------------------------------
# The client

def connect(address: str, timeout: float = 8.0):
    """A ``dask.distributed.Client`` for ``address``: ``tcp://HOST:PORT`` (a running ``dask
    scheduler``) or ``local:N`` (a LocalCluster of N worker processes, one thread each, on this
    machine). The caller closes it (and its cluster: ``client.cluster``).

    Raises ``ConnectionError`` naming the address if no scheduler answers within ``timeout`` s.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency of the package's [distributed] extra
        raise ImportError("vitrail: distributed recovery needs dask and distributed "
                          "(pip install 'dask[distributed]')") from exc
    if address.startswith("local:"):
        try:
            n = int(address[len("local:"):])
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"scheduler '{address}': local:N needs a number of worker processes N >= 1")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster)
    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise ConnectionError(f"no Dask scheduler answered at '{address}' within {timeout:g} s ({exc}); start one "
                              f"with 'dask scheduler' and workers with 'dask worker {address}'") from None


def recover_tiled_distributed(observations, illuminations, geometry, output, *, client, progress=None,
                              threads: int = 0, retries: int = 2, **options) -> dict:
    """``vitrail.recover_tiled`` with its tiles computed by the workers of ``client`` (see the module
    docstring). Same arguments and result, plus ``workers`` (tiles computed per worker address).
    ``threads`` is per task (0: the worker machine's cores over its task slots)."""
    from distributed import as_completed

    output = os.path.abspath(os.fspath(output))
    if options.get("scratch"):
        options["scratch"] = os.path.abspath(os.fspath(options["scratch"]))
    obs_spec, obs_data = _input_for(observations, "observations", client)
    ill_spec, ill_data = _input_for(illuminations, "illuminations", client)
    # The client's own view of the inputs: the owner computes the job descriptor from it.
    obs_local = _open_input(obs_spec, observations if obs_spec.recipe is None else None)
    ill_local = _open_input(ill_spec, illuminations if ill_spec.recipe is None else None)
    started = time.perf_counter()
    with _vitrail.TiledJob(obs_local, ill_local, geometry, output, role="owner", threads=threads, **options) as owner:
        key = hashlib.sha1((owner.scratch + "\n" + owner.descriptor).encode()).hexdigest()[:16]
        run = uuid.uuid4().hex[:8]
        spec = _JobSpec(key, geometry, output, dict(options, scratch=owner.scratch), obs_spec, ill_spec)
        spec_future = client.scatter(spec, broadcast=True, hash=False)
        T, passes = owner.tiles, owner.passes
        total = T * len(passes) + 1
        counts = {"first": [0, 0], "final": [0, 0]}  # computed, reused
        workers: Dict[str, int] = {}
        done = 0
        channels = obs_local.shape[3] if isinstance(obs_local, np.ndarray) else obs_local.channels
        pixel_channels = geometry.camera_size[0] * geometry.camera_size[1] * int(
            channels() if callable(channels) else channels)

        def report(fraction: float, status: str = "") -> None:
            if progress is None:
                return
            if status and hasattr(progress, "status"):
                progress.status(status)
            if progress(min(1.0, fraction)) is False:
                raise KeyboardInterrupt

        futures = []
        try:
            for pass_ in passes:
                bounds = owner.mu_bounds() if pass_ == "final" and len(passes) > 1 else None
                todo = []
                for t in range(T):
                    if owner.is_finished(pass_, t):
                        counts[pass_][1] += 1
                        done += 1
                    else:
                        todo.append(t)
                report(done / total)
                # Keys name the job and this run: a resume right after a cancel must not meet the
                # cancelled run's tasks, still being released by the scheduler (it answered
                # "cancelled for reason: lost dependencies" when both had the same keys).
                futures = [client.submit(_compute_tile, spec_future, obs_data, ill_data, pass_, t, owner.tile_region(t),
                                         bounds, threads,
                                         key=f"vitrail-{key}-{run}-{pass_}-{t}", retries=retries, pure=False)
                           for t in todo]
                pass_start, pass_done = time.perf_counter(), 0
                for future in as_completed(futures):
                    info = future.result()  # raises the task's error (tile, worker, cause)
                    counts[pass_][0 if info["computed"] else 1] += 1
                    workers[info["worker"]] = workers.get(info["worker"], 0) + 1
                    done += 1
                    pass_done += 1
                    rate = pass_done / T * pixel_channels / max(1e-9, time.perf_counter() - pass_start)
                    report(done / total, f"{pass_} pass: {pass_done}/{len(todo)} tiles, {rate:,.0f} px-ch/s")
                futures = []
            result = owner.write_file()
        except KeyboardInterrupt:
            client.cancel(futures)
            raise _vitrail.Cancelled("recover_tiled: cancelled (finished tiles are kept for a resume)") from None
        except BaseException:
            client.cancel(futures)
            raise
        result["tiles_computed"], result["tiles_reused"] = counts["final"]
        result["first_pass_tiles_computed"], result["first_pass_tiles_reused"] = counts["first"]
        result["tiles_corrupt"] = owner.corrupt_tiles
        result["workers"] = workers
        result["seconds"] = time.perf_counter() - started
        md = result["metadata"]
        md["tiles_computed"], md["tiles_reused"] = counts["final"]
        md["tiles_corrupt"] = owner.corrupt_tiles
        if len(passes) > 1:
            md["first_pass_tiles_computed"], md["first_pass_tiles_reused"] = counts["first"]
        report(1.0)
        return result
