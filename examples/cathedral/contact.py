"""A contact sheet: the animation's frames in a grid, each labelled, as one PNG (matplotlib)."""
from __future__ import annotations

import math
import os
from typing import Optional, Sequence, Tuple


def contact_sheet(paths: Sequence[str], out: str, *, labels: Optional[Sequence[str]] = None, columns: Optional[int] = None,
                  title: str = "VITRAIL: a day in the nave", dpi: int = 100) -> Tuple[int, int]:
    """Writes the frames at ``paths`` in a grid to ``out``; returns the sheet's (height, width) in pixels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    if not paths:
        raise ValueError("contact_sheet: no frames given")
    images = []
    for pth in paths:
        if not os.path.isfile(pth):
            raise FileNotFoundError(f"contact_sheet: frame {pth} does not exist")
        images.append(mpimg.imread(pth)[..., :3])
    h, w = images[0].shape[:2]
    for pth, im in zip(paths, images):
        if im.shape[:2] != (h, w):
            raise ValueError(f"contact_sheet: {pth} is {im.shape[1]}x{im.shape[0]}, the first frame is {w}x{h}")
    n = len(images)
    cols = columns or min(n, max(1, int(math.ceil(math.sqrt(n * 9 / 16 * w / h)))))
    rows = int(math.ceil(n / cols))
    scale = max(1.0, 240.0 / w)           # tiny quick-run frames are drawn at a readable size
    cell_w, cell_h = w * scale / dpi, (h * scale + 18) / dpi
    head = 0.5   # inches above the grid for the title
    fig, axes = plt.subplots(rows, cols, figsize=(cols * cell_w, rows * cell_h + head), dpi=dpi, squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if k < n:
            ax.imshow(images[k], interpolation="nearest")
            if labels is not None:
                ax.set_title(labels[k], fontsize=7, pad=2)
    fig.suptitle(title, fontsize=9, y=1 - 0.08 / (rows * cell_h + head))
    fig.subplots_adjust(left=0.005, right=0.995, bottom=0.005, top=1 - head / (rows * cell_h + head), wspace=0.02,
                        hspace=0.25)
    tmp = out + ".tmp.png"
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    os.replace(tmp, out)
    sheet = mpimg.imread(out)
    return int(sheet.shape[0]), int(sheet.shape[1])
