"""Writing matplotlib figures as PNG and SVG, without pyplot.

Figures are built as :class:`matplotlib.figure.Figure` objects on the non-interactive Agg canvas
(no global backend, no window, safe in threads and on machines without a display). matplotlib is
imported only by the modules that draw, so ``flocklab --help`` never loads it.

>>> import tempfile
>>> from pathlib import Path
>>> from flocklab.figure_files import figure_paths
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


def check_plot_dir(out_dir: Path, names: Iterable[str], *, option: str, force: bool, force_flag: str) -> None:
    """Before the work: refuse (:class:`~flocklab.cli.CliError` naming ``option``) a plot folder that
    is a file, or that holds one of the figure files when ``force`` (the command's ``force_flag``,
    named in the message) is false."""
    from flocklab.cli import CliError

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CliError(f"{option} {out}: is a file; give a folder for the figures")
    taken = [p for p in figure_paths(out, names) if p.exists()]
    if taken and not force:
        raise CliError(f"{option} {taken[0]}: exists; refusing to replace it (add {force_flag})")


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
    from matplotlib import rc_context

    out.mkdir(parents=True, exist_ok=True)
    written = []
    # No date and a fixed id salt in the SVG: the same data give the same file.
    with rc_context({"svg.hashsalt": "flocklab"}):
        for name, fig in figures.items():
            for ext in FORMATS:
                path = out / f"{name}.{ext}"
                fig.savefig(path, format=ext, dpi=DPI, metadata={"Date": None} if ext == "svg" else None)
                written.append(path)
    return written
