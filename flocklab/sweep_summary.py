"""Per-parameter summary of a sweep's results: success rate and the spread of convergence time and
``E / d^2`` over the runs with each value of each swept field.

A run that never converged counts as an infinite convergence time, so the median is infinite
(``None`` in JSON, "never" on the terminal) when half the runs or more never converged. Runs that
raised count in ``runs`` and ``errors`` and as failures in the success rate, but not in the
quantiles.

>>> import pyarrow as pa
>>> from flocklab.sweep_summary import summarise
>>> table = pa.table({"run": ["a", "b"], "param.r": [0.3, 0.35], "error": [None, None],
...                   "components": [1, 1], "collisions": [0, 0],
...                   "deviation_energy_normalized": [0.002, 0.02], "convergence_time": [5.0, None]})
>>> [(s["field"], s["value"], s["success_rate"]) for s in summarise(table)]
[(None, None, 0.5), ('r', 0.3, 1.0), ('r', 0.35, 0.0)]
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyarrow as pa

from flocklab.sweep_results import PARAM, param_fields, success


def summarise(table: pa.Table) -> list[dict[str, Any]]:
    """One entry for all runs (``field`` and ``value`` ``None``), then one per value of each
    swept field in ascending order: ``runs``, ``errors``, ``success_rate`` (0 to 1), and
    ``convergence_time_median``/``_p90`` (s) and ``energy_median``/``_p90`` (``E / d^2``)."""
    ok = success(table)
    failed = np.asarray(table.column("error").is_valid().to_numpy(zero_copy_only=False), dtype=bool)
    conv = np.array([math.inf if t is None else t for t in table.column("convergence_time").to_pylist()])
    energy = np.array([math.nan if e is None else e
                       for e in table.column("deviation_energy_normalized").to_pylist()])
    out = [_entry(None, None, np.ones(len(table), dtype=bool), ok, failed, conv, energy)]
    for field in param_fields(table):
        values = table.column(PARAM + field).to_pylist()
        shown = [tuple(v) if isinstance(v, list) else v for v in values]
        distinct = sorted(set(shown), key=lambda v: (v is None, str(type(v)), v if v is not None else 0))
        for value in distinct:
            mask = np.array([v == value and (v is None) == (value is None) for v in shown], dtype=bool)
            out.append(_entry(field, list(value) if isinstance(value, tuple) else value, mask, ok, failed, conv, energy))
    return out


def _entry(field: str | None, value: Any, mask: np.ndarray, ok: np.ndarray, failed: np.ndarray,
           conv: np.ndarray, energy: np.ndarray) -> dict[str, Any]:
    ran = mask & ~failed
    return {
        "field": field,
        "value": value,
        "runs": int(mask.sum()),
        "errors": int((mask & failed).sum()),
        "success_rate": float(ok[mask].mean()) if mask.any() else None,
        "convergence_time_median": _quantile(conv[ran], 0.5),
        "convergence_time_p90": _quantile(conv[ran], 0.9),
        "energy_median": _quantile(energy[ran], 0.5),
        "energy_p90": _quantile(energy[ran], 0.9),
    }


def _quantile(values: np.ndarray, q: float) -> float | None:
    """The ``q`` quantile (the lower of the two middle values, so an infinite one is only taken
    when it is the answer); ``None`` for no values or an infinite answer."""
    if values.size == 0:
        return None
    x = float(np.quantile(values, q, method="lower"))
    return x if math.isfinite(x) else None


def table_text(entries: list[dict[str, Any]]) -> str:
    """The summary as a text table for the terminal."""
    def num(x: float | None, fmt: str, missing: str) -> str:
        return missing if x is None else format(x, fmt)

    head = ("parameter", "value", "runs", "errors", "success", "conv med", "conv p90", "E/d^2 med", "E/d^2 p90")
    rows = [head]
    for e in entries:
        rows.append((
            "all runs" if e["field"] is None else e["field"],
            "" if e["field"] is None else ("-" if e["value"] is None else str(e["value"])),
            str(e["runs"]), str(e["errors"]),
            num(None if e["success_rate"] is None else 100 * e["success_rate"], ".0f", "-") + "%",
            _seconds(e["convergence_time_median"], e),
            _seconds(e["convergence_time_p90"], e),
            num(e["energy_median"], ".4f", "-"), num(e["energy_p90"], ".4f", "-"),
        ))
    widths = [max(len(r[k]) for r in rows) for k in range(len(head))]
    lines = ["  ".join(c.ljust(w) if k < 2 else c.rjust(w) for k, (c, w) in enumerate(zip(r, widths, strict=True)))
             for r in rows]
    return "\n".join(line.rstrip() for line in lines)


def _seconds(x: float | None, entry: dict[str, Any]) -> str:
    if x is not None:
        return f"{x:.1f} s"
    return "-" if entry["runs"] == entry["errors"] else "never"
