"""Writing matplotlib figures as PNG and SVG, without pyplot.

Figures are built as :class:`matplotlib.figure.Figure` objects on the non-interactive Agg canvas
(no global backend, no window, safe in threads and on machines without a display). matplotlib is
imported only by the modules that draw, so ``flocklab --help`` never loads it.

>>> import tempfile
>>> from pathlib import Path
>>> folder = Path(tempfile.mkdtemp())
>>> [p.name for p in figure_paths(folder, ["metrics"])]
['metrics.png', 'metrics.svg']
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FORMATS = ("png", "svg")
"""The formats every figure is written in."""

DPI = 150
"""Resolution of the PNG files, dots per inch."""


def new_figure(width_in: float, height_in: float) -> Figure:
    """An empty figure of that size (inches) on an Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_paths(out_dir: Path, names: Iterable[str]) -> list[Path]:
    """The files figures ``names`` are written to in ``out_dir``: ``<name>.png`` and ``<name>.svg``."""
    return [Path(out_dir) / f"{name}.{ext}" for name in names for ext in FORMATS]


def check_free(paths: Iterable[Path], *, force: bool) -> None:
    """Refuse (``FileExistsError`` naming the first one) when one of ``paths`` exists and not ``force``."""
    taken = [p for p in paths if p.exists()]
    if taken and not force:
        raise FileExistsError(f"{taken[0]}: exists; refusing to replace it")


def save_figures(figures: Mapping[str, Figure], out_dir: str | Path, *, force: bool = False) -> list[Path]:
    """Write each figure as ``out_dir/<name>.png`` and ``.svg`` (the folder is created); returns the files.

    Raises
    ------
    FileExistsError
        One of the files exists and ``force`` is false (checked before anything is written).
    """
    out = Path(out_dir)
    paths = figure_paths(out, figures)
    check_free(paths, force=force)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in figures.items():
        for ext in FORMATS:
            path = out / f"{name}.{ext}"
            # No date in the SVG's metadata: the same run gives the same file.
            fig.savefig(path, format=ext, dpi=DPI, metadata={"Date": None} if ext == "svg" else None)
            written.append(path)
    return written
