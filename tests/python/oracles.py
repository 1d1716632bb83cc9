"""Independent oracles for the tests: the banded LTM as an explicit (dense or scipy.sparse) matrix.

Everything here is re-derived from docs/conventions.md in plain numpy, without calling the library's
geometry (only its sizes, window and affine coefficients are read from a BandGeometry):

* camera pixel (x, y) has centre (x + 0.5, y + 0.5) and maps to the light plane at
  u = (x + 0.5) W_l / W_c, v = (y + 0.5) H_l / H_c, or through the affine map
  u = a x + b y + c, v = d x + e y + f applied to the centre;
* its window is the w x w block of light pixels centred on (floor(u), floor(v)); window cell
  (i, j) (row i, column j) is light pixel (column floor(u) - h + j, row floor(v) - h + i),
  h = (w - 1) / 2; cells off the light plane are structural zeros;
* arrays are (H, W, C), flattened row-major, so camera pixel n = y W_c + x, light pixel
  m = v W_l + u, and the interleaved index of (pixel, channel) is pixel * C + channel.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def sizes(geometry):
    """((W_c, H_c), (W_l, H_l), w, affine or None) of a BandGeometry."""
    return tuple(geometry.camera_size), tuple(geometry.light_size), int(geometry.window), geometry.affine


BLIND = -(2**28)  # the anchor of a pixel that sees no light plane (BandGeometry.kBlindAnchor)


def light_positions(geometry):
    """(u, v), each (H_c, W_c) float64: where each camera pixel centre lands on the light plane
    (NaN where it sees none)."""
    (wc, hc), (wl, hl), _, affine = sizes(geometry)
    ys, xs = np.mgrid[0:hc, 0:wc]
    cx, cy = xs + 0.5, ys + 0.5
    kind = getattr(geometry, "map_kind", "scaling" if affine is None else "affine")
    lx, ly = getattr(geometry, "light_offset", (0, 0))
    if kind == "dense":
        m = np.asarray(geometry.camera_to_light, np.float64)
        return m[..., 0] - lx, m[..., 1] - ly
    if kind == "homography":
        H = np.asarray(geometry.homography, np.float64)
        ox, oy = geometry.camera_offset
        X, Y = cx + ox, cy + oy
        w = H[2, 0] * X + H[2, 1] * Y + H[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(w > 0, (H[0, 0] * X + H[0, 1] * Y + H[0, 2]) / w, np.nan)
            v = np.where(w > 0, (H[1, 0] * X + H[1, 1] * Y + H[1, 2]) / w, np.nan)
        # The library floors in the map's frame, then subtracts the integer offset (exact).
        return u - lx, v - ly
    if affine is None:
        # (x + 1/2) W_l / W_c: the product is exact in float64 and the quotient is correctly
        # rounded, so its floor is the exact floor of the rational number.
        return cx * wl / wc, cy * hl / hc
    a, b, c, d, e, f = affine
    return a * cx + b * cy + c, d * cx + e * cy + f


def anchors(geometry):
    """(a_x, a_y), each (H_c, W_c) int64: floor of the mapped centre; BLIND where it sees no light."""
    u, v = light_positions(geometry)
    blind = np.isnan(u)
    u, v = np.where(blind, 0, u), np.where(blind, 0, v)
    return np.where(blind, BLIND, np.floor(u)).astype(np.int64), np.where(blind, BLIND, np.floor(v)).astype(np.int64)


def window_light_index(geometry):
    """(H_c, W_c, w, w) int64: flat light index of each window cell, -1 on structural zeros."""
    (wc, hc), (wl, hl), w, _ = sizes(geometry)
    ax, ay = anchors(geometry)
    h = (w - 1) // 2
    jj, ii = np.meshgrid(np.arange(w), np.arange(w))  # ii: row i, jj: column j
    col = ax[:, :, None, None] - h + jj[None, None]
    row = ay[:, :, None, None] - h + ii[None, None]
    inside = (col >= 0) & (col < wl) & (row >= 0) & (row < hl)
    return np.where(inside, row * wl + col, -1)


def distinct_windows(geometry):
    """Number of distinct windows (distinct anchors) over the camera."""
    ax, ay = anchors(geometry)
    return len(set(zip(ax.ravel().tolist(), ay.ravel().tolist())))


def _triplets(ltm):
    """(rows, cols, vals) of the full interleaved T (N C x M C) of an Ltm."""
    g = ltm.geometry
    (wc, hc), (wl, hl), w, _ = sizes(g)
    band = np.asarray(ltm.band(), dtype=np.float64)
    C = ltm.channels
    coupled = band.ndim == 6
    idx = window_light_index(g)  # (H, W, w, w)
    n = (np.arange(hc)[:, None] * wc + np.arange(wc)[None, :])  # (H, W)
    rows, cols, vals = [], [], []
    for c in range(C):
        for s in range(C if coupled else 1):
            src = c if not coupled else s
            wts = band[:, :, c, s] if coupled else band[:, :, c]
            keep = idx >= 0
            nn = np.broadcast_to(n[:, :, None, None], idx.shape)[keep]
            rows.append(nn * C + c)
            cols.append(idx[keep] * C + src)
            vals.append(wts[keep])
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def sparse_T(ltm):
    """T as a scipy.sparse CSR matrix, (N C) x (M C), acting on light.reshape(-1) of an
    (H_l, W_l, C) light; duplicate entries (none expected) are summed."""
    g = ltm.geometry
    (wc, hc), (wl, hl), _, _ = sizes(g)
    C = ltm.channels
    r, c, v = _triplets(ltm)
    return sp.coo_matrix((v, (r, c)), shape=(wc * hc * C, wl * hl * C)).tocsr()


def dense_T(ltm):
    """T as a dense float64 array, (N C) x (M C), built by explicit loops (a second,
    deliberately naive derivation of the same mapping)."""
    g = ltm.geometry
    (wc, hc), (wl, hl), w, affine = sizes(g)
    band = np.asarray(ltm.band(), dtype=np.float64)
    C = ltm.channels
    coupled = band.ndim == 6
    h = w // 2
    T = np.zeros((wc * hc * C, wl * hl * C))
    for y in range(hc):
        for x in range(wc):
            if affine is None:
                u = (x + 0.5) * wl / wc
                v = (y + 0.5) * hl / hc
            else:
                a, b, cc, d, e, f = affine
                u = a * (x + 0.5) + b * (y + 0.5) + cc
                v = d * (x + 0.5) + e * (y + 0.5) + f
            axx, ayy = int(np.floor(u)), int(np.floor(v))
            for i in range(w):
                for j in range(w):
                    lu, lv = axx - h + j, ayy - h + i
                    if not (0 <= lu < wl and 0 <= lv < hl):
                        continue
                    m = lv * wl + lu
                    for c in range(C):
                        if coupled:
                            for s in range(C):
                                T[(y * wc + x) * C + c, m * C + s] += band[y, x, c, s, i, j]
                        else:
                            T[(y * wc + x) * C + c, m * C + c] += band[y, x, c, i, j]
    return T


def channel_T(ltm, c):
    """Per-channel block T_c (N x M) of a per-channel Ltm: y[:, :, c] = T_c l[:, :, c]."""
    C = ltm.channels
    return sparse_T(ltm)[c::C, c::C].toarray()


def broadcast_light(light, channels):
    """An (H, W, C_l) or (H, W) light as (H, W, channels): grey light is copied to every channel."""
    light = np.asarray(light, dtype=np.float64)
    if light.ndim == 2:
        light = light[:, :, None]
    if light.shape[2] == 1 and channels > 1:
        light = np.repeat(light, channels, axis=2)
    return light


def relight_oracle(ltm, light, matrix=None):
    """y = T l in float64 through an explicit matrix (sparse by default)."""
    g = ltm.geometry
    (wc, hc), _, _, _ = sizes(g)
    T = sparse_T(ltm) if matrix is None else matrix
    l = broadcast_light(light, ltm.channels).reshape(-1)
    return np.asarray(T @ l).reshape(hc, wc, ltm.channels)


def random_band(geometry, channels, rng, density=0.7, coupled=False, low=0.0):
    """A random non-negative band (H_c, W_c, C, [C,] w, w) float32 with structural zeros at 0
    and compact support (about `density` of the on-plane cells non-zero)."""
    (wc, hc), _, w, _ = sizes(geometry)
    idx = window_light_index(geometry)
    shape = (hc, wc, channels) + ((channels,) if coupled else ()) + (w, w)
    band = rng.uniform(low, 1.0, size=shape) * (rng.random(shape) < density)
    inside = idx >= 0
    inside = inside.reshape((hc, wc, 1) + ((1,) if coupled else ()) + (w, w))
    return np.where(inside, band, 0.0).astype(np.float32)


def window_measurements(geometry, L, x, y, channel):
    """(L_n, cells): L_n (n x P, float64) = the light of camera pixel (x, y)'s on-plane window
    cells over the P frames of L (P, H_l, W_l, C_l), rows in window-cell (row-major) order;
    cells the flat window-cell indices (i w + j) of those rows."""
    idx = window_light_index(geometry)[y, x].reshape(-1)
    cells = np.nonzero(idx >= 0)[0]
    L = np.asarray(L, dtype=np.float64)
    c = channel if L.shape[3] > 1 else 0
    flat = L[..., c].reshape(L.shape[0], -1)  # (P, M)
    return flat[:, idx[cells]].T, cells
