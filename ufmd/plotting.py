"""matplotlib for every figure ufmd writes: the Agg backend (no display needed) and how a
figure becomes a PNG file. Imported only by the figure modules, never by the daemon."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

DPI = 110
#: zlib's fastest level: files about 11 % larger than at the default level 6, and drawing
#: the identify command's 14 figures about 15 % faster.
PNG_COMPRESS_LEVEL = 1


def save(figure: Figure, path: Path) -> Path:
    figure.savefig(path, dpi=DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    plt.close(figure)
    return path
