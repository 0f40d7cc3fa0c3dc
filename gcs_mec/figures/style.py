"""One look for every figure: column widths, 8-9 pt fonts, one colour per mode."""

from __future__ import annotations

import contextlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLUMN_IN = 3.5   # IEEE single column
DOUBLE_IN = 7.16  # IEEE double column

MODE_COLOURS = {  # colour-blind safe (Okabe-Ito)
    "dt1": "#0072B2",
    "dt2": "#009E73",
    "p2p": "#D55E00",
    "rw1": "#CC79A7",
    "rw2": "#E69F00",
}
MODE_LABELS = {"dt1": "DT mode 1", "dt2": "DT mode 2", "p2p": "P2P", "rw1": "Random walk 1", "rw2": "Random walk 2"}
TAU_CMAP = "viridis"
DPI = 300  # PNG resolution (the PDF is vector)

RC = {
    "font.size": 8,
    "axes.labelsize": 8,
    "axes.titlesize": 8.5,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "axes.linewidth": 0.6,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "lines.linewidth": 1.0,
    "lines.markersize": 3.5,
    "axes.grid": True,
    "grid.linewidth": 0.4,
    "grid.alpha": 0.35,
    "axes.axisbelow": True,
    "legend.frameon": False,
    "savefig.dpi": 300,
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "font.family": "DejaVu Sans",
}


def colour(mode: str) -> str:
    return MODE_COLOURS.get(mode, "#555555")


def label(mode: str) -> str:
    return MODE_LABELS.get(mode, mode)


@contextlib.contextmanager
def paper_style():
    """rcParams for paper figures, restored afterwards."""
    with matplotlib.rc_context(RC):
        yield


def save(fig, out_base: Path, dpi: int | None = None) -> list[Path]:
    """Write ``out_base``.png and .pdf; close the figure; return the paths."""
    dpi = DPI if dpi is None else dpi
    out_base = Path(out_base)
    out_base.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        p = out_base.with_suffix(f".{ext}")
        fig.savefig(p, dpi=dpi)  # exact column width: constrained layout, no tight bbox
        paths.append(p)
    plt.close(fig)
    return paths
