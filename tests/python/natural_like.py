"""Natural-light stand-ins for tests: frames like a sky seen through a window over a day.

``frames(light_size, P, seed)`` uses ``vitrail.simulate.natural_illumination`` (real HDRIs,
daytime hours, screened by ``vitrail.screen_frames``) when the package has it, else :func:`ensemble`: smooth, positive, strongly correlated frames —
a sky gradient whose brightness follows the day plus a few smooth cloud fields drifting across
the light plane, each with its own colour and slowly varying weight. Like real skies these span
few directions per window (ill-conditioned ``L_n``) and never span a projected line, a
checkerboard or zero-mean random patterns.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter


def ensemble(light_size, P, seed=0, channels=3, clouds=6):
    """(P, H_l, W_l, channels) float32, all positive."""
    W, H = (int(v) for v in light_size)
    rng = np.random.default_rng(seed)
    pad = 2 * max(W, H)
    fields = [gaussian_filter(rng.random((H + pad, W + pad)), s, mode="wrap") for s in rng.uniform(1.5, 4, clouds)]
    fields = [(f - f.min()) / (f.max() - f.min()) for f in fields]
    velocity = rng.uniform(-0.6, 0.6, (clouds, 2))
    colour = rng.uniform(0.3, 1.0, (clouds, channels))
    t = np.arange(P)
    weight = 1 + 0.8 * np.sin(2 * np.pi * (t[:, None] / P * rng.uniform(0.5, 2, clouds) + rng.random(clouds)))
    yy = np.mgrid[0:H, 0:W][0]
    sky = (0.6 + 0.4 * (1 - yy / H))[..., None] * np.array([0.5, 0.7, 1.0])[:channels]
    L = np.zeros((P, H, W, channels), np.float32)
    for p in range(P):
        frame = sky * (0.5 + 0.5 * np.sin(np.pi * (p + 0.5) / P))
        for i in range(clouds):
            oy, ox = (velocity[i] * p).round().astype(int) % pad
            frame = frame + weight[p, i] * fields[i][oy:oy + H, ox:ox + W][..., None] * colour[i]
        L[p] = frame
    return L


def frames(light_size, P, seed=0, channels=3):
    """Natural light frames: the real-HDRI ensemble when available, else :func:`ensemble`."""
    import vitrail
    import vitrail.simulate as sim

    if hasattr(sim, "natural_illumination"):
        # Daytime only, then the paper's screening (night and sun-behind frames rejected).
        L, _ = sim.natural_illumination(tuple(light_size), P, seed=seed, hours=(6.0, 20.0), channels=channels)
        if hasattr(vitrail, "screen_frames"):
            L = L[vitrail.screen_frames(L).kept]
        return np.ascontiguousarray(L, dtype=np.float32)
    return ensemble(light_size, P, seed=seed, channels=channels)
