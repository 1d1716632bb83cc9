"""Small helpers shared by the example scripts: test lights, tone mapping, PNG writing."""
from __future__ import annotations

import os

import numpy as np


def projected_line(light_size, width=2, angle_deg=20.0, channels=3):
    """A bright line across the light plane (the paper's Fig. 16 stimulus)."""
    W, H = light_size
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    a = np.deg2rad(angle_deg)
    d = np.abs((xx - W / 2) * np.sin(a) - (yy - H / 2) * np.cos(a))
    img = (d <= width / 2).astype(np.float32)
    return np.repeat(img[..., None], channels, axis=2)


def checkerboard(light_size, cell=8, channels=3):
    """A checkerboard projected on the glass (the paper's Fig. 18 stimulus)."""
    W, H = light_size
    yy, xx = np.mgrid[0:H, 0:W]
    img = (((xx // cell) + (yy // cell)) % 2).astype(np.float32)
    return np.repeat(img[..., None], channels, axis=2)


def floodlight(light_size, channels=3):
    W, H = light_size
    return np.ones((H, W, channels), np.float32)


def to_display(img, exposure=1.0):
    """Scene-linear float image -> 8-bit sRGB-encoded array (simple clamp, sRGB OETF)."""
    x = np.clip(np.asarray(img, np.float64) * exposure, 0.0, 1.0)
    x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    x = (x * 255.0 + 0.5).astype(np.uint8)
    if x.ndim == 3 and x.shape[2] == 1:
        x = x[..., 0]
    return x


def save_png(path, img, exposure=1.0):
    import matplotlib.image

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    disp = to_display(img, exposure)
    matplotlib.image.imsave(path, disp, cmap="gray" if disp.ndim == 2 else None)
    return path
