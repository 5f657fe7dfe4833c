"""A PNG sheet of a library's ores (matplotlib, headless): the previews beside the sample
libraries and beside each imported ESICUP library."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["preview"]


def preview(lib: dict, path: str | Path) -> None:
    """Draw every ore of the library JSON ``lib`` (training-only ores in blue) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ores = lib["ores"]
    n = len(ores)
    cols = min(8, n)
    nrows = (n + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(1.6 * cols, 1.8 * nrows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, o in zip(axes.ravel(), ores, strict=False):
        m = np.array([[c == "1" for c in r] for r in o["rows"]], float)
        train = bool(o.get("train_only"))
        ax.imshow(m, cmap="Blues" if train else "copper_r", vmin=0, vmax=1.3)
        ax.set_title(o["id"] + (" (train)" if train else ""), fontsize=7)
    title = f"{lib['name']}  (unit {lib['unit_length_mm']:g} mm"
    if "default" in lib.get("bins", {}):
        L, W = lib["bins"]["default"]
        title += f", bin {L}x{W}"
    fig.suptitle(title + ")", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
