"""Renders the cathedral's time-of-day animation with Cycles (CPU), one frame at a time so that
each frame reports its progress and time, and records where the windows and the floor patches
they light fall in each frame (for checks on the frames)."""
from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import Callable, Dict, List, Optional

import numpy as np

from . import scene as scn


@contextlib.contextmanager
def _quiet_stdout():
    """Cycles prints a line per tile and sample to the process's fd 1: keep the demo's output readable."""
    sys.stdout.flush()
    fd = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(fd, 1)
        os.close(fd)


def floor_points(spec: "scn.SceneSpec") -> Dict[str, tuple]:
    """Floor points in front of each lancet (where its light falls) and on the nave's axis."""
    pts = {}
    for w in spec.windows:
        if w.kind == "lancet":
            inward = -np.asarray(w.normal, float)
            p = np.asarray(w.centre, float) + inward * 2.0
            pts[f"floor_{w.name}"] = (float(p[0]), float(p[1]), 0.0)
    pts["floor_axis"] = (0.0, 7.0, 0.0)
    return pts


def window_points(spec: "scn.SceneSpec"):
    """A point on the glass of each window (the rose's between two spokes, away from the hub) in
    world space, and the window-image pixel (x, y) it shows."""
    pts, pix = {}, {}
    W_c, H_c = spec.window_pixels
    for w in spec.windows:
        a, b = (0.31 * w.width * np.cos(np.pi / 12), 0.31 * w.width * np.sin(np.pi / 12)) if w.kind == "rose" else (0.0, 0.0)
        c, r, up = np.asarray(w.centre, float), np.asarray(w.right, float), np.asarray(w.up, float)
        pts[w.name] = tuple((c + a * r + b * up - 0.01 * np.asarray(w.normal, float)).tolist())
        u0, v0, u1, v1 = w.uv_rect
        u = u0 + (a / w.width + 0.5) * (u1 - u0)
        v = v0 + (0.5 - b / w.height) * (v1 - v0)          # from the image top
        pix[w.name] = (float(u * W_c), float(v * H_c))
    return pts, pix


def render_animation(spec: "scn.SceneSpec", frames_dir: str, window_images: Optional[Callable[[int], Dict[str, np.ndarray]]],
                     progress: Optional[Callable[[int, int, float], None]] = None, frames: Optional[List[int]] = None,
                     reference: Optional[Callable[[int], Dict[str, np.ndarray]]] = None) -> List[dict]:
    """Builds the scene and renders frames 1..len(spec.camera_y) to ``frames_dir/frame_0001.png``...

    ``window_images(frame)`` returns {window name: relit image (H, W, 3)} for the Image Texture
    mode (None in the Vitrail Window node mode, where the node relights from the World).
    ``progress(done, total, seconds_of_last_frame)`` is called after each frame. In node mode,
    ``reference(frame)`` ({window name: relit image}) is compared with what each node computed
    (the PSNR is recorded per frame): the add-on and the demo relight the same LTM from the same sky.
    Returns one record per frame: path, seconds, sky rotation, camera y, and the pixel
    positions of each window centre and floor point.
    """
    import bpy

    os.makedirs(frames_dir, exist_ok=True)
    built = scn.build(spec)
    scene = bpy.context.scene
    cam = built["camera"]
    todo = frames or list(range(1, len(spec.camera_y) + 1))
    points, glass_pixels = window_points(spec)
    points.update(floor_points(spec))
    records = []
    for i, f in enumerate(todo):
        t0 = time.perf_counter()
        scene.frame_set(f)
        if window_images is not None:
            images = window_images(f)
            for name, img in built["images"].items():
                scn.set_window_image(img, images[name])
        node_psnr = {}
        if reference is not None and built["nodes"]:
            ref = reference(f)
            for name, node in built["nodes"].items():
                got = scn.node_image(node)
                want = ref.get(name)
                if got is not None and want is not None and got.shape == want.shape:
                    mse = float(np.mean((got - want) ** 2))
                    peak = float(want.max())
                    node_psnr[name] = 10 * np.log10(peak ** 2 / mse) if mse > 0 else float("inf")
                else:
                    node_psnr[name] = None
        path = os.path.join(frames_dir, f"frame_{f:04d}.png")
        scene.render.filepath = path
        with _quiet_stdout():
            bpy.ops.render.render(write_still=True)
        if not os.path.isfile(path):
            raise RuntimeError(f"Cycles did not write frame {f} to {path}")
        secs = time.perf_counter() - t0
        records.append({
            "frame": f, "path": os.path.relpath(path, os.path.dirname(frames_dir)), "seconds": secs,
            "sky_rotation": float(spec.sky_rotation[f - 1]), "camera_y": float(spec.camera_y[f - 1]),
            "pixels": {k: scn.project(scene, cam, p) for k, p in points.items()},
            "window_image_pixels": glass_pixels,
            "node_vs_demo_psnr_db": node_psnr,
        })
        if progress is not None:
            progress(i + 1, len(todo), secs)
    return records
