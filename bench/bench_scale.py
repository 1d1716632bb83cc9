#!/usr/bin/env python3
"""A Rose-window-scale run: tiled, out-of-core recovery of a window whose observations are rendered
region by region on demand, locally and on a 2-worker Dask LocalCluster, extrapolated to the
paper's Rose window (36.1 M camera pixels, 1.89 M light pixels, P = 138 sky frames, K = 1024).

The per-pixel problem is the Rose window's — window 9, K atoms learnt on a second slab, P natural
light frames, ≈ 4.37 camera pixels per light pixel per axis — on a square slab of the camera
(--camera, default 512²). Tiles are independent, so the time of the whole window is the slab's
time per pixel-channel times the window's 108 M pixel-channels, and peak memory is bounded by the
tile, not by the window (run two --camera sizes to see it stay put).

Observations: `ProceduralWindow`, a picklable stack source; each 64² block of the camera is its own
procedural slab (`vitrail.simulate.glass` on the block's light crop, seeded by the block) and a
read renders y = T ℓ for the blocks the region covers, all frames at once, cached per region.

Printed (each line with threads, versions, load): pixel-channels/s end to end, wall time, peak RSS
of every process, where the time goes (rendering the observations, solves, pruning, the rest:
scheduling, reading, the file), relit PSNR against the truth under held-out light (another sky and a
floodlight), and the extrapolated time of the whole Rose window on this box and on N workers.

    .venv/bin/python bench/bench_scale.py                       # 512² slab, K = 1024, P = 138
    .venv/bin/python bench/bench_scale.py --method banded       # eq. (7) on the same slab
    .venv/bin/python bench/bench_scale.py --smoke               # seconds (CI)
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import threading
import time

import numpy as np

import vitrail
import vitrail.simulate as sim

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _peers  # noqa: E402

ROSE_CAMERA_PIXELS = 36.1e6
ROSE_LIGHT_PIXELS = 1.89e6
ROSE_RATIO = (ROSE_CAMERA_PIXELS / ROSE_LIGHT_PIXELS) ** 0.5  # ≈ 4.37 camera pixels per light pixel per axis
BLOCK = 64


class ProceduralWindow:
    """Observations y = T ℓ of a procedural window, rendered region by region (a stack source).

    `truth_block(bx, by)` is block (bx, by)'s LTM on its light crop; reads render every frame of
    the blocks a region covers once and serve the frames from that cache (recover_tiled reads a
    tile's region frame by frame)."""

    def __init__(self, geometry, lights, seed=0, noise=0.01):
        self.geometry, self.lights, self.seed, self.noise = geometry, np.ascontiguousarray(lights, np.float32), seed, noise
        W, H = geometry.camera_size
        self.frames, self.size, self.channels = int(lights.shape[0]), (W, H), 3
        self._init_cache()

    def _init_cache(self):
        self._lock = threading.Lock()
        self._region, self._stack = None, None
        self.render_seconds = 0.0

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_") and k != "render_seconds"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._init_cache()

    def describe(self, frame):
        return f"procedural window seed {self.seed}, frame {frame}"

    def truth_block(self, bx, by):
        g = self.geometry
        W, H = g.camera_size
        x, y = bx * BLOCK, by * BLOCK
        t = vitrail.tile_geometry(g, x, y, min(BLOCK, W - x), min(BLOCK, H - y))
        glass = sim.glass(t["geometry"], channels=3, material="heterogeneous", seed=self.seed * 100003 + by * 1009 + bx,
                          threads=1)
        return glass.ltm, t["light"]

    def render(self, lights, x, y, width, height, noise=True):
        """(P, height, width, 3) observations of the region under `lights` (P, H_l, W_l, C)."""
        out = np.zeros((lights.shape[0], height, width, 3), np.float32)
        for by in range(y // BLOCK, (y + height - 1) // BLOCK + 1):
            for bx in range(x // BLOCK, (x + width - 1) // BLOCK + 1):
                ltm, (lx, ly, lw, lh) = self.truth_block(bx, by)
                Yb = ltm.relight_stack(np.ascontiguousarray(lights[:, ly:ly + lh, lx:lx + lw]), threads=1)
                x0, y0 = bx * BLOCK, by * BLOCK
                ax, ay = max(x, x0), max(y, y0)
                bx1, by1 = min(x + width, x0 + Yb.shape[2]), min(y + height, y0 + Yb.shape[1])
                out[:, ay - y:by1 - y, ax - x:bx1 - x] = Yb[:, ay - y0:by1 - y0, ax - x0:bx1 - x0]
        if noise and self.noise > 0:
            rng = np.random.default_rng([self.seed, x, y, width, height])
            out += rng.normal(0, self.noise * max(1e-12, float(np.sqrt(np.mean(out ** 2)))), out.shape).astype(np.float32)
        return out

    def read(self, frame, x, y, width, height):
        with self._lock:
            if self._region != (x, y, width, height):
                t0 = time.perf_counter()
                self._stack = self.render(self.lights, x, y, width, height)
                self._region = (x, y, width, height)
                self.render_seconds += time.perf_counter() - t0
            return self._stack[frame]


def reset_peak_rss() -> None:
    """Restart this process's peak-RSS count (Linux: VmHWM; a forked worker inherits its parent's)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def peak_rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def learn_dictionary(atoms, seed, window=9):
    """K atoms learnt on a second slab (another seed), as a user would."""
    side = 96 if atoms <= 256 else 128
    g = vitrail.BandGeometry(camera_size=(side, side), light_size=(side // 4, side // 4), window=window)
    slab = sim.glass(g, channels=3, material="heterogeneous", seed=seed + 7919)
    return vitrail.learn_dictionary(slab.ltm, atoms=atoms, shift=0, epsilon=0.02, seed=seed, epochs=4)


def held_out_psnr(path, source, tiles, lights):
    """Relit PSNR of the recovered file against the truth, over `tiles` (x, y, w, h), per light."""
    ltm = vitrail.load(path)
    out = {}
    for name, light in lights.items():
        relit = ltm.relight(light)
        ref = np.concatenate([source.render(light[None], *t, noise=False)[0].ravel() for t in tiles])
        got = np.concatenate([relit[y:y + h, x:x + w].ravel() for x, y, w, h in tiles])
        # Peak: the reference's largest value (vitrail.psnr's convention), over every tile at once.
        out[name] = float(10 * np.log10(float(ref.max()) ** 2 / max(1e-300, float(np.mean((got - ref) ** 2)))))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", type=int, default=512, help="side of the square camera slab (pixels)")
    ap.add_argument("--atoms", type=int, default=1024)
    ap.add_argument("--patterns", type=int, default=138, help="P, natural-light frames")
    ap.add_argument("--method", choices=["sparse", "coupled", "banded"], default="sparse",
                    help="eq. (10), eq. (12) or eq. (7)")
    ap.add_argument("--light", choices=["natural", "gaussian"], default="natural")
    ap.add_argument("--tile", type=int, default=256)
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (0: no cluster run)")
    ap.add_argument("--extrapolate-workers", type=int, nargs="*", default=[8, 32],
                    help="N machines like this one to extrapolate to")
    _peers.add_common_arguments(ap)
    args = ap.parse_args(argv)
    if args.smoke:
        args.camera, args.atoms, args.patterns, args.tile = 64, 32, 30, 32
        args.extrapolate_workers = [8]
    T = _peers.threads(args.threads)
    ctx = _peers.context(T, "distributed")
    print(f"# {_peers.context_line(ctx, peer=False)}")

    side = args.camera
    light_side = max(9, int(round(side / ROSE_RATIO)))
    g = vitrail.BandGeometry(camera_size=(side, side), light_size=(light_side, light_side), window=9)
    if args.light == "natural":
        frames = sim.natural_illumination(g.light_size, frames=args.patterns + 2, seed=3)
        frames = np.asarray(frames[0] if isinstance(frames, tuple) else frames, np.float32)
        L, held = frames[:args.patterns], {"held-out sky frame": frames[args.patterns]}
    else:
        L = sim.patterns("gaussian", args.patterns, light_size=g.light_size, channels=1, seed=3)
        L = np.repeat(L, 3, axis=3)
        held = {"held-out gaussian": np.repeat(sim.patterns("gaussian", 1, light_size=g.light_size, channels=1,
                                                            seed=99)[0], 3, axis=2)}
    held["floodlight"] = np.ones((light_side, light_side, 3), np.float32)
    source = ProceduralWindow(g, L, seed=1)

    options = {"tile": args.tile, "threads": args.threads}
    if args.method != "banded":
        t0 = time.perf_counter()
        D = learn_dictionary(args.atoms, seed=2)
        print(f"dictionary: K = {D.size if hasattr(D, 'size') else args.atoms} atoms learnt on a second slab in "
              f"{time.perf_counter() - t0:.1f} s (not timed below)")
        options.update(method="sparse", dictionary=D, mu="auto" if args.method == "sparse" else 1e30,
                       coupled=args.method == "coupled", shift=0)
    what = {"sparse": "eq. (10)", "coupled": "eq. (12)", "banded": "eq. (7)"}[args.method]
    pc = side * side * 3
    print(f"slab: camera {side}x{side}, light {light_side}x{light_side} ({side / light_side:.2f} camera px per light px), "
          f"window 9, P = {args.patterns} {args.light} frames, {what}, tile {args.tile}: {pc:,} pixel-channels")

    # Where the time goes, on one tile in memory: rendering, solves, pruning.
    t = min(args.tile, side)
    t0 = time.perf_counter()
    Yt = source.render(L, 0, 0, t, t)
    render_tile = time.perf_counter() - t0
    tg = vitrail.tile_geometry(g, 0, 0, t, t)
    Lt = np.ascontiguousarray(L[:, tg["light"][1]:tg["light"][1] + tg["light"][3], tg["light"][0]:tg["light"][0] + tg["light"][2]])
    split = {}
    if args.method == "banded":
        t0 = time.perf_counter()
        vitrail.recover_banded(Yt, Lt, tg["geometry"], threads=args.threads)
        split["solve"] = time.perf_counter() - t0
    else:
        kw = dict(coupled=options["coupled"], threads=args.threads)
        mu = options["mu"] if args.method == "sparse" else None
        # Fastest of two runs each: a shared machine's noise only ever adds time.
        def timed(prune, working_set=True):
            t0 = time.perf_counter()
            vitrail.recover_sparse(Yt, Lt, tg["geometry"], options["dictionary"], mu, 0, prune=prune,
                                   working_set=working_set, **kw)
            return time.perf_counter() - t0
        split["solve"] = min(timed(False) for _ in range(2))
        split["prune"] = max(0.0, min(timed(True) for _ in range(2)) - split["solve"])
        # The same solves over the whole dictionary (no working set), for the record.
        split["solve_whole_dictionary"] = min(timed(False, working_set=False) for _ in range(2))
    tile_pc = t * t * 3
    split["render"] = render_tile
    print(f"one {t}x{t} tile in memory: render {render_tile:.2f} s, solve {split['solve']:.2f} s"
          + (f", prune {split['prune']:.2f} s" if "prune" in split else "")
          + f" -> solve {tile_pc / split['solve']:,.0f} px-ch/s on {T} thread(s)"
          + (f" (over the whole dictionary, working_set=False: {split['solve_whole_dictionary']:.2f} s,"
             f" {tile_pc / split['solve_whole_dictionary']:,.0f} px-ch/s)" if "solve_whole_dictionary" in split else ""))

    results = {}
    tiles_for_psnr = [(0, 0, t, t), (side - t, side - t, t, t)]
    with tempfile.TemporaryDirectory(prefix="vitrail-scale-") as tmp:
        rss0 = peak_rss_mb()
        reset_peak_rss()
        src = ProceduralWindow(g, L, seed=1)
        t0 = time.perf_counter()
        report = vitrail.recover_tiled(src, L, g, os.path.join(tmp, "local.exr"), **options)
        wall = time.perf_counter() - t0
        psnr = held_out_psnr(os.path.join(tmp, "local.exr"), source, tiles_for_psnr, held)
        rest = wall - src.render_seconds - (split["solve"] + split.get("prune", 0)) / tile_pc * pc
        results["local"] = dict(wall_s=wall, px_ch_per_s=pc / wall, peak_rss_mb=peak_rss_mb(), rss_before_mb=rss0,
                                render_s=src.render_seconds, psnr=psnr, tiles=report["tiles"])
        print(f"local tiled, {T} thread(s): {wall:.1f} s, {pc / wall:,.0f} px-ch/s end to end; render "
              f"{src.render_seconds:.1f} s, solves ~{split['solve'] / tile_pc * pc:.1f} s"
              + (f", pruning ~{split['prune'] / tile_pc * pc:.1f} s" if "prune" in split else "")
              + f", rest (reads, scheduling, file) ~{rest:.1f} s; peak RSS {peak_rss_mb():.0f} MB")
        print("  relit PSNR vs truth: " + ", ".join(f"{k} {v:.1f} dB" for k, v in psnr.items()))
        if args.workers > 0:
            from distributed import Client, LocalCluster

            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
            try:
                client.run(reset_peak_rss)
                reset_peak_rss()
                t0 = time.perf_counter()
                rep = vitrail.recover_tiled(ProceduralWindow(g, L, seed=1), L, g, os.path.join(tmp, "cluster.exr"),
                                            client=client, **dict(options, threads=1))
                cwall = time.perf_counter() - t0
                rss = client.run(peak_rss_mb)
                same = open(os.path.join(tmp, "cluster.exr"), "rb").read() == open(os.path.join(tmp, "local.exr"), "rb").read()
                results["cluster"] = dict(wall_s=cwall, px_ch_per_s=pc / cwall, workers=args.workers,
                                          worker_peak_rss_mb=list(rss.values()), client_peak_rss_mb=peak_rss_mb(),
                                          identical_file=same, tiles_per_worker=rep["workers"])
                print(f"LocalCluster, {args.workers} worker process(es) x 1 thread: {cwall:.1f} s, {pc / cwall:,.0f} "
                      f"px-ch/s; worker peak RSS {', '.join(f'{v:.0f}' for v in rss.values())} MB; file identical to "
                      f"the local run: {same}")
            finally:
                client.close()
                cluster.close()

    rose_pc = ROSE_CAMERA_PIXELS * 3
    rate = results["local"]["px_ch_per_s"]
    hours = rose_pc / rate / 3600
    lines = [f"whole Rose window ({rose_pc / 1e6:.0f} M pixel-channels) at {rate:,.0f} px-ch/s: {hours:.1f} h on this "
             f"{os.cpu_count()}-core box"]
    per_machine = results.get("cluster", results["local"])["px_ch_per_s"]
    for n in args.extrapolate_workers:
        lines.append(f"{rose_pc / (per_machine * n) / 3600:.2f} h on {n} such machines (tiles independent; assumes "
                     f"shared storage keeps up)")
    print("extrapolated: " + "; ".join(lines))
    _peers.write_json(args.json, ctx, camera=side, light=light_side, atoms=args.atoms, patterns=args.patterns,
                      method=args.method, light_kind=args.light, tile=args.tile, split_one_tile=split,
                      runs=results, rose_hours_this_box=hours,
                      rose_hours_on={str(n): rose_pc / (per_machine * n) / 3600 for n in args.extrapolate_workers})


if __name__ == "__main__":
    main()
