"""Peak memory of the tiled, out-of-core recovery (vitrail.recover_tiled) against its stated bound
and against an in-memory run (vitrail.recover_banded), on a stack stored on disk
(observations and illuminations).

    PYTHONPATH=build/python .venv/bin/python bench/bench_tiled_memory.py [--camera 512 384] [--frames 40]
    .venv/bin/python bench/bench_tiled_memory.py --smoke      # a few seconds (CI)

Each measurement runs in a fresh process and reports the peak resident set (VmHWM, what ru_maxrss
reads, reset after imports and a tiny warm-up run through /proc/self/clear_refs) minus the resident
set at that point (the baseline). The observations are
raw float32 files, one per frame, read region by region with pread (no memory mapping, whose
touched pages would count as resident): only the tiled run never holds a whole stack.

The bound (recovery/tiled.h), for a tile of A = tile² camera pixels, a light crop of A_l light
pixels, P frames, C channels (C_l light channels), window ν and a file strip of R camera rows:
    4 P (2 A C + 3 A_l C_l)        the tile's stacks, the next tile's (read ahead), the light
                                   again as per-pixel series
  + 2 · 4 A C ν                    one tile of output (and its copy into the scratch file)
  + 3 · 4 W_c R C ν                the strip being written (tile rows read, strip LTM, mosaic)
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time

CHILD = textwrap.dedent(r"""
    import json, os, resource, sys, time
    import numpy as np
    import vitrail

    def status(key):
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024

    def reset_peak():
        # Linux: writing 5 to clear_refs resets the peak resident set (VmHWM, what ru_maxrss reads)
        # to the current one, so that earlier transients (imports, warm-up) do not mask the run.
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            return True
        except OSError:
            return False

    cfg = json.loads(sys.argv[1])
    P, H, W, C = cfg["frames"], cfg["height"], cfg["width"], cfg["channels"]
    g = vitrail.BandGeometry(camera_size=(W, H), light_size=(cfg["light_w"], cfg["light_h"]), window=cfg["window"])

    class RawStack:
        # Frames as raw float32 (H, W, C) files, read by region with pread: nothing mapped.
        def __init__(self, d, name, W, H, C):
            self.frames, self.size, self.channels, self.name = P, (W, H), C, name
            self.fds = [os.open(os.path.join(d, f"{name}{p:03d}.raw"), os.O_RDONLY) for p in range(P)]
        def read(self, frame, x, y, width, height):
            W, H = self.size
            C = self.channels
            out = np.zeros((height, width, C), np.float32)
            x0, x1 = max(x, 0), min(x + width, W)
            for r in range(max(y, 0), min(y + height, H)):
                b = os.pread(self.fds[frame], (x1 - x0) * C * 4, ((r * W) + x0) * C * 4)
                out[r - y, x0 - x:x1 - x] = np.frombuffer(b, np.float32).reshape(-1, C)
            return out
        def describe(self, frame):
            return f"{self.name}{frame:03d}.raw"
        def load(self):
            W, H = self.size
            out = np.empty((P, H, W, self.channels), np.float32)
            for p in range(P):
                out[p] = np.fromfile(os.path.join(cfg["dir"], f"{self.name}{p:03d}.raw"), np.float32).reshape(out.shape[1:])
            return out

    # Warm-up on a tiny problem: code pages, thread pools and allocator arenas touched here are
    # part of the baseline, not of the run's data.
    gw = vitrail.BandGeometry(camera_size=(16, 16), light_size=(8, 8), window=cfg["window"])
    Lw = np.random.default_rng(0).random((P, 8, 8, 1), np.float32)
    Yw = np.random.default_rng(1).random((P, 16, 16, C), np.float32)
    vitrail.recover_banded(Yw, Lw, gw).save(cfg["out"])
    vitrail.recover_tiled(Yw, Lw, gw, cfg["out"], tile=8, resume=False)
    os.unlink(cfg["out"])
    ys = RawStack(cfg["dir"], "y", W, H, C)
    ls = RawStack(cfg["dir"], "l", cfg["light_w"], cfg["light_h"], 1)
    peak_was_reset = reset_peak()
    base = status("VmRSS")
    t0 = time.perf_counter()
    if cfg["mode"] == "tiled":
        r = vitrail.recover_tiled(ys, ls, g, cfg["out"], tile=cfg["tile"], resume=False)
        info = {"tiles": r["tiles"]}
    else:
        ltm = vitrail.recover_banded(ys.load(), ls.load(), g)
        ltm.save(cfg["out"])
        info = {}
    seconds = time.perf_counter() - t0
    peak = status("VmHWM") if peak_was_reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps(dict(info, baseline=base, peak=peak, seconds=seconds, peak_was_reset=peak_was_reset)))
""")


def prepare(d, args):
    import numpy as np
    import vitrail
    import vitrail.simulate as sim
    W, H = args.camera
    g = vitrail.BandGeometry(camera_size=(W, H), light_size=(W // 2, H // 2), window=args.window)
    truth = sim.glass(g, channels=3, material="heterogeneous", seed=1).ltm
    L = sim.patterns("gaussian", args.frames, light_size=g.light_size, channels=1, seed=2)
    Y = sim.observe(truth, L, noise=0.01, seed=3)
    for p in range(args.frames):
        Y[p].tofile(os.path.join(d, f"y{p:03d}.raw"))
        L[p].tofile(os.path.join(d, f"l{p:03d}.raw"))
    return g, Y.nbytes, L.nbytes


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--camera", type=int, nargs=2, default=(512, 384), metavar=("W", "H"))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--window", type=int, default=5)
    ap.add_argument("--tile", type=int, default=64)
    ap.add_argument("--smoke", action="store_true", help="a few seconds at a tiny size (CI)")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args()
    if args.smoke:
        args.camera, args.frames, args.tile = (96, 64), 30, 32
    W, H = args.camera
    C, P, w = 3, args.frames, args.window
    nu = w * w
    with tempfile.TemporaryDirectory(prefix="vitrail-bench-tiled-") as d:
        g, ybytes, lbytes = prepare(d, args)
        cfg = dict(dir=d, frames=P, width=W, height=H, channels=C, light_w=W // 2, light_h=H // 2, window=w,
                   tile=args.tile)
        results = {}
        for mode in ("tiled", "memory"):
            c = dict(cfg, mode=mode, out=os.path.join(d, f"{mode}.exr"))
            env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
            out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(c)], capture_output=True, text=True,
                                 env=env)
            if out.returncode != 0:
                sys.exit(f"{mode} run failed:\n{out.stderr}")
            results[mode] = json.loads(out.stdout.strip().splitlines()[-1])
        import vitrail
        import numpy as np
        a = vitrail.load(os.path.join(d, "tiled.exr")).band()
        b = vitrail.load(os.path.join(d, "memory.exr")).band()
        maxdiff = float(np.abs(a - b).max() / np.abs(b).max())

    A = args.tile * args.tile
    crop = (args.tile // 2 + w - 1 + 2) ** 2  # light crop of a tile (s = 1/2), anchors rounded
    strip_rows = -(-64 // w) * w // w  # band mosaic tile height / w
    bound = 4 * P * (2 * A * C + 3 * crop * 1) + 2 * 4 * A * C * nu + 3 * 4 * W * strip_rows * C * nu
    mib = 1 << 20
    print(f"camera {W}x{H}, light {W // 2}x{H // 2}, window {w}, P = {P}, C = {C}, tile {args.tile}")
    print(f"observations on disk: {ybytes / mib:.1f} MiB; illuminations {lbytes / mib:.1f} MiB; "
          f"band (output) {H * W * C * nu * 4 / mib:.1f} MiB")
    print(f"stated bound (recovery/tiled.h): {bound / mib:.1f} MiB")
    print(f"{'run':8s} {'peak RSS':>10s} {'above baseline':>15s} {'seconds':>8s}")
    for mode, r in results.items():
        print(f"{mode:8s} {r['peak'] / mib:9.1f}M {(r['peak'] - r['baseline']) / mib:14.1f}M {r['seconds']:8.2f}")
    t, m = results["tiled"], results["memory"]
    print(f"tiled / in-memory, peak above baseline: {(t['peak'] - t['baseline']) / (m['peak'] - m['baseline']):.3f}; "
          f"time: {t['seconds'] / m['seconds']:.2f}")
    print(f"tiled above baseline / stated bound: {(t['peak'] - t['baseline']) / bound:.2f}")
    print(f"max |tiled - in-memory| / max weight: {maxdiff:.2e}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(dict(args=vars(args), bound=bound, runs=results, max_relative_difference=maxdiff), f, indent=1)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
