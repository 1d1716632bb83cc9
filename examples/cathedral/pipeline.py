"""Resumable stages on disk: each stage has parameters, inputs (earlier stages) and output files.

A stage's key is a hash of its parameters and of the keys of the stages it depends on; its
record (``<out>/stages/<name>.json``) holds the key, the outputs, the seconds it took and what
it measured. A stage whose record has the same key and whose outputs all exist is skipped and
its measured figures are read back; ``force`` reruns everything.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from typing import Callable, Dict, List


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and callable(x.item):  # numpy scalars
        return x.item()
    if isinstance(x, float) or isinstance(x, (int, str, bool)) or x is None:
        return x
    return str(x)


class Pipeline:
    def __init__(self, out: str, *, force: bool = False, log: Callable[[str], None] = print):
        self.out = os.path.abspath(out)
        self.force = force
        self.log = log
        self.records: Dict[str, dict] = {}
        self.timings: List[dict] = []
        os.makedirs(os.path.join(self.out, "stages"), exist_ok=True)

    def path(self, *parts: str) -> str:
        return os.path.join(self.out, *parts)

    def _record_path(self, name: str) -> str:
        return self.path("stages", f"{name}.json")

    def key(self, name: str, params: dict, deps: List[str]) -> str:
        blob = json.dumps({"stage": name, "params": _jsonable(params),
                           "deps": {d: self.records[d]["key"] for d in deps}}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def run(self, index: int, total: int, name: str, title: str, fn: Callable[[], dict], *, params: dict,
            outputs: List[str], deps: List[str] = (), always: bool = False) -> dict:
        """Runs ``fn() -> result dict`` unless an up-to-date record exists (or ``always``); returns the result."""
        deps = list(deps)
        key = self.key(name, params, deps)
        rec_path = self._record_path(name)
        if not self.force and not always and os.path.isfile(rec_path):
            try:
                with open(rec_path) as f:
                    rec = json.load(f)
            except (OSError, ValueError):
                rec = None
            if rec and rec.get("key") == key and all(os.path.exists(self.path(o)) for o in rec.get("outputs", [])):
                self.records[name] = rec
                self.timings.append({"stage": name, "seconds": 0.0, "cpu_seconds": 0.0, "skipped": True,
                                     "earlier_seconds": rec.get("seconds")})
                self.log(f"[{index}/{total}] {title}: up to date, skipped (took {rec.get('seconds', 0):.1f} s when run)")
                return rec["result"]
        self.log(f"[{index}/{total}] {title} ...")
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        secs, cpu = time.perf_counter() - w0, time.process_time() - c0
        missing = [o for o in outputs if not os.path.exists(self.path(o))]
        if missing:
            raise RuntimeError(f"stage {name} finished without writing {missing}")
        # A result may ask to be redone next time (an optional part failed): its record never matches.
        rec = {"stage": name, "key": "retry" if result.get("retry") else key, "params": _jsonable(params), "deps": deps, "outputs": list(outputs),
               "seconds": secs, "cpu_seconds": cpu, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
               "result": _jsonable(result)}
        tmp = rec_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(rec, f, indent=2)
        os.replace(tmp, rec_path)
        self.records[name] = rec
        self.timings.append({"stage": name, "seconds": secs, "cpu_seconds": cpu, "skipped": False})
        self.log(f"      done in {secs:.1f} s (CPU {cpu:.1f} s)")
        return rec["result"]

    def timing_table(self) -> str:
        lines = [f"{'stage':<12} {'wall s':>8} {'CPU s':>8}  note", "-" * 44]
        for t in self.timings:
            note = f"skipped (took {t['earlier_seconds']:.1f} s)" if t["skipped"] else ""
            lines.append(f"{t['stage']:<12} {t['seconds']:8.1f} {t['cpu_seconds']:8.1f}  {note}")
        tot = sum(t["seconds"] for t in self.timings)
        cpu = sum(t["cpu_seconds"] for t in self.timings)
        lines.append("-" * 44)
        lines.append(f"{'total':<12} {tot:8.1f} {cpu:8.1f}")
        return "\n".join(lines)
