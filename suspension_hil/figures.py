"""Figure files, headless: matplotlib on the Agg backend, and one way to save a figure (what
the run plots, the reproduction report and a campaign's plots all use)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def save_figure(fig: Any, path: Path) -> Path:
    """Tight layout, 110 dpi, the folder made, the figure closed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
