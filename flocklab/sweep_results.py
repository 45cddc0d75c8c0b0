"""The results of a sweep: one Parquet row per run, their folder, reading and the success rule.

The row contract (docs/sweeps.md): ``run`` (the run's key, :func:`flocklab.sweep_file.run_key`),
``seed`` (int64), one ``param.<field>`` column per swept field (typed as its values), every key of
``flocklab sim --json`` but the seed under its own name (:data:`FIGURES`; null for a failed run),
``version`` (flocklab's) and ``error`` (null when the run succeeded). Units are SI.

The results folder holds ``sweep.json`` (which sweep wrote it) and part files
``part-NNNNNN.parquet``, each written to a hidden temporary file and renamed into place, so a part
is complete or absent; a leftover temporary file (the writer was killed) is ignored with a warning.
When a run key appears in several parts, the part with the highest number holds its row.

>>> import pyarrow as pa
>>> from flocklab.sweep_results import success
>>> table = pa.table({"error": [None, None, "ValueError: x"], "components": [1, 2, None],
...                   "collisions": [0, 0, None], "deviation_energy_normalized": [0.005, 0.005, None]})
>>> success(table).tolist()
[True, False, False]
"""

from __future__ import annotations

import json
import os
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from flocklab import __version__

#: The keys of ``flocklab sim --json`` (its ``seed`` is the row's ``seed``) and their column types.
FIGURES: dict[str, pa.DataType] = {
    "scenario": pa.string(),
    "agents": pa.int64(),
    "dim": pa.int64(),
    "vehicle": pa.string(),
    "controller": pa.string(),
    "dt": pa.float64(),
    "steps": pa.int64(),
    "sim_time": pa.float64(),
    "d": pa.float64(),
    "r": pa.float64(),
    "deviation_energy": pa.float64(),
    "deviation_energy_normalized": pa.float64(),
    "delta": pa.float64(),
    "edges": pa.int64(),
    "components": pa.int64(),
    "connected_time": pa.float64(),
    "min_distance": pa.float64(),
    "final_min_distance": pa.float64(),
    "collisions": pa.int64(),
    "centroid_to_rendezvous": pa.float64(),
    "convergence_threshold": pa.float64(),
    "convergence_time": pa.float64(),
    "wall_time": pa.float64(),
}

SUCCESS_MAX_ENERGY = 0.01
"""Largest final ``E / d^2`` of a successful run (with one component and no collision)."""

PARAM = "param."
MEASURED = ("wall_time",)
"""Columns that are measured, not computed: they differ between two runs of the same sweep."""

_KINDS = {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64(), "str": pa.string(),
          "vector": pa.list_(pa.float64())}
_PART = re.compile(r"part-(\d{6,})\.parquet")
MANIFEST = "sweep.json"


class ResultsError(Exception):
    """A results folder that cannot be read or does not belong to the sweep at hand."""


def schema(kinds: Mapping[str, str]) -> pa.Schema:
    """The row schema of a sweep whose swept fields have these kinds (see
    :attr:`flocklab.sweep_file.Sweep.kinds`), in this order."""
    return pa.schema([("run", pa.string()), ("seed", pa.int64()),
                      *((PARAM + f, _KINDS[k]) for f, k in kinds.items()),
                      *FIGURES.items(), ("version", pa.string()), ("error", pa.string())])


def row(key: str, seed: int, params: Mapping[str, Any], figures: Mapping[str, Any] | None,
        error: str | None) -> dict[str, Any]:
    """One run's row: its figures (``flocklab sim --json``'s dict) or its error."""
    out: dict[str, Any] = {"run": key, "seed": seed}
    out.update({PARAM + f: list(v) if isinstance(v, tuple) else v for f, v in params.items()})
    if figures is not None:
        missing = set(FIGURES) - set(figures)
        if missing:
            raise ValueError(f"the run's figures lack {', '.join(sorted(missing))}")
    out.update({k: None if figures is None else figures[k] for k in FIGURES})
    out["version"] = __version__
    out["error"] = error
    return out


# -- the folder ----------------------------------------------------------------------------------


def parts(folder: Path) -> list[Path]:
    """The complete part files of a results folder, in the order they were written."""
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _PART.fullmatch(p.name))]
    return [p for _, p in sorted(found)]


def leftovers(folder: Path) -> list[Path]:
    """Temporary part files a killed writer left behind."""
    return sorted(p for p in folder.iterdir() if p.name.startswith(".part-") and p.name.endswith(".tmp"))


def write_part(folder: Path, table: pa.Table) -> Path:
    """Write rows as the folder's next part file, atomically (temporary file, fsync, rename)."""
    existing = parts(folder)
    number = int(_PART.fullmatch(existing[-1].name).group(1)) + 1 if existing else 1
    final = folder / f"part-{number:06d}.parquet"
    tmp = folder / f".{final.name}.tmp"
    with open(tmp, "wb") as f:
        pq.write_table(table, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    return final


def read_manifest(folder: Path) -> dict[str, Any] | None:
    """The folder's ``sweep.json``, or ``None`` when it has none."""
    path = folder / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from None


def write_manifest(folder: Path, manifest: Mapping[str, Any]) -> None:
    """Write ``sweep.json`` atomically."""
    tmp = folder / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, folder / MANIFEST)


# -- reading -------------------------------------------------------------------------------------


def read_results(path: str | Path) -> pa.Table:
    """Every complete row of a sweep's results (a results folder or one Parquet file), each run
    once, sorted by the swept parameters (column order, nulls last), then seed, then run key.

    A part file that cannot be read (torn by a crash, truncated by a copy) and leftover temporary
    files are skipped with a warning naming them.
    """
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = parts(path)
        for tmp in leftovers(path):
            warnings.warn(f"{tmp}: unfinished part file (a writer was killed), ignored", stacklevel=2)
    else:
        raise ResultsError(f"{path}: no such results folder or file")
    tables = []
    for f in files:
        try:
            tables.append(pq.read_table(f))
        except (OSError, pa.ArrowException) as exc:
            warnings.warn(f"{f}: unreadable part file, ignored ({exc})", stacklevel=2)
    if not tables:
        if path.is_file():
            raise ResultsError(f"{path}: not a readable Parquet file")
        return schema({}).empty_table()
    table = pa.concat_tables(tables, promote_options="default")
    table = _last_of_each_run(table)
    return table.take(_order(table))


def _last_of_each_run(table: pa.Table) -> pa.Table:
    keys = table.column("run").to_pylist()
    last = {k: i for i, k in enumerate(keys)}
    if len(last) == len(keys):
        return table
    return table.take(pa.array(sorted(last.values()), type=pa.int64()))


def _order(table: pa.Table) -> pa.Array:
    """Row order: each scalar ``param.`` column ascending (nulls last), then seed, then run key
    (sorted in Python: pyarrow's null placement per key is too recent a feature to rely on)."""
    names = [c for c in table.column_names if c.startswith(PARAM)
             and not pa.types.is_list(table.schema.field(c).type)] + ["seed", "run"]
    columns = [table.column(c).to_pylist() for c in names]
    keys = [[(v is None, v if v is not None else 0) for v in col] for col in columns]
    order = sorted(range(table.num_rows), key=lambda i: [k[i] for k in keys])
    return pa.array(order, type=pa.int64())


def success(table: pa.Table) -> np.ndarray:
    """Runs that succeeded: no error, one component, no collision and final ``E/d^2`` at most
    :data:`SUCCESS_MAX_ENERGY`; a boolean array, one per row."""
    ok = pc.and_kleene(pc.and_kleene(pc.is_null(table.column("error")), pc.equal(table.column("components"), 1)),
                       pc.and_kleene(pc.equal(table.column("collisions"), 0),
                                     pc.less_equal(table.column("deviation_energy_normalized"), SUCCESS_MAX_ENERGY)))
    return np.asarray(pc.fill_null(ok, False).to_numpy(zero_copy_only=False), dtype=bool)


def param_fields(table: pa.Table) -> list[str]:
    """The swept fields of a results table (its ``param.`` columns, prefix removed)."""
    return [c[len(PARAM):] for c in table.column_names if c.startswith(PARAM)]
