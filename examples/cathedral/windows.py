"""The windows of the nave and the nave's size: plain data, no bpy (the relighting stage needs
them outside Blender too)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence, Tuple

import numpy as np

Vec3 = Tuple[float, float, float]


@dataclass
class WindowSpec:
    """One window opening.

    name : unique object name; kind : "rose" (circular, ``width`` = diameter) or "lancet"
    (rectangle under an equilateral pointed arch); centre : world position of the opening's
    centre on the wall's inner face; normal : outward normal; width, height : metres;
    uv_rect : (u0, v0, u1, v1), the part of the window image this opening shows
    (0..1, v measured from the image's top).
    """

    name: str
    kind: str
    centre: Vec3
    normal: Vec3
    width: float
    height: float
    uv_rect: Tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0)

    @property
    def up(self) -> Vec3:
        return (0.0, 0.0, 1.0)

    @property
    def right(self) -> Vec3:
        return tuple(np.cross(np.asarray(self.normal, float), np.asarray(self.up, float)).tolist())


@dataclass
class NaveSpec:
    width: float = 10.0
    length: float = 26.0
    height: float = 13.0
    wall: float = 0.4
    pillar_radius: float = 0.38
    pillar_x: float = 3.1
    pillar_y: Sequence[float] = (4.0, 8.5, 13.0, 17.5, 22.0)


def default_windows(nave: NaveSpec = NaveSpec()) -> List[WindowSpec]:
    """The rose in the west wall and four lancets (two per side wall), each showing a different
    vertical strip of the window image so that the lancets do not repeat one another."""
    x = nave.width / 2 - 0.02
    rose = WindowSpec("rose", "rose", (0.0, 0.02, 8.6), (0.0, -1.0, 0.0), 5.4, 5.4)
    lancets = []
    strips = [(0.06, 0.30), (0.30, 0.54), (0.50, 0.74), (0.72, 0.96)]
    for i, (side, y) in enumerate([(+1, 6.3), (+1, 15.3), (-1, 6.3), (-1, 15.3)]):
        u0, u1 = strips[i]
        lancets.append(WindowSpec(f"lancet_{'S' if side > 0 else 'N'}{1 + (i % 2)}", "lancet",
                                  (side * x, y, 6.4), (float(side), 0.0, 0.0), 1.5, 5.6,
                                  (u0, 0.04, u1, 0.96)))
    return [rose] + lancets
