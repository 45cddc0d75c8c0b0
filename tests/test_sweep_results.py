"""Sweep results: the row contract, the folder of part files, reading, the success rule, the summary."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from flocklab import __version__
from flocklab.commands.sim import report
from flocklab.sweep_file import from_mapping
from flocklab.sweep_results import FIGURES, read_results, row, schema, success, write_part
from flocklab.sweep_run import run_one
from flocklab.sweep_summary import summarise, table_text

SWEEP = {"scenario": "paper-7", "seeds": 2, "set": {"steps": 10, "vehicle": {"model": "integrator"}},
         "grid": {"r": [0.3, 0.35], "vehicle": {"dither": [True, False]}}}


def test_the_figures_are_the_keys_of_sim_json() -> None:
    sweep = from_mapping(SWEEP)
    figures = run_one(sweep.runs[0].scenario)
    assert set(figures) == set(FIGURES) | {"seed"}
    assert list(FIGURES) == [k for k in figures if k != "seed"]
    assert report.__module__ == "flocklab.commands.sim"


def test_the_row_contract(tmp_path: Path) -> None:
    sweep = from_mapping(SWEEP)
    run = sweep.runs[3]
    rows = [row(run.key, run.seed, run.params, run_one(run.scenario), None),
            row("x;seed=9", 9, {"r": 0.3}, None, "ValueError: boom")]
    write_part(tmp_path, pa.Table.from_pylist(rows, schema=schema(sweep.kinds)))
    table = read_results(tmp_path)
    assert table.column_names == ["run", "seed", "param.r", "param.vehicle.dither", *FIGURES, "version", "error"]
    assert table.schema.field("seed").type == pa.int64()
    assert table.schema.field("param.r").type == pa.float64()
    assert table.schema.field("param.vehicle.dither").type == pa.bool_()
    assert table.schema.field("convergence_time").type == pa.float64()
    first, failed = table.to_pylist()
    assert first["run"] == "r=0.3;vehicle.dither=false;seed=1" and first["seed"] == 1
    assert first["param.vehicle.dither"] is False and first["version"] == __version__ and first["error"] is None
    assert failed["error"] == "ValueError: boom" and failed["param.vehicle.dither"] is None
    assert all(failed[k] is None for k in FIGURES)


def _table(keys: list[str], seeds: list[int], r: list[float | None], energy: float = 0.001) -> pa.Table:
    rows = [row(k, s, {"r": x} if x is not None else {}, dict.fromkeys(FIGURES, None) | {
        "components": 1, "collisions": 0, "deviation_energy_normalized": energy, "convergence_time": 1.0}, None)
        for k, s, x in zip(keys, seeds, r, strict=True)]
    return pa.Table.from_pylist(rows, schema=schema({"r": "float"}))


def test_rows_are_sorted_by_parameters_then_seed_and_the_last_part_wins(tmp_path: Path) -> None:
    write_part(tmp_path, _table(["b1", "a0", "n"], [1, 0, 0], [0.35, 0.3, None]))
    write_part(tmp_path, _table(["a1", "b0"], [1, 0], [0.3, 0.35]))
    write_part(tmp_path, _table(["a0"], [0], [0.3], energy=0.5))
    table = read_results(tmp_path)
    assert table.column("run").to_pylist() == ["a0", "a1", "b0", "b1", "n"]
    assert table.column("deviation_energy_normalized").to_pylist()[0] == 0.5


def test_a_torn_part_and_a_leftover_temporary_file_are_skipped_with_a_warning(tmp_path: Path) -> None:
    write_part(tmp_path, _table(["a0"], [0], [0.3]))
    good = write_part(tmp_path, _table(["a1"], [1], [0.3]))
    torn = tmp_path / "part-000003.parquet"
    torn.write_bytes(good.read_bytes()[:-40])
    (tmp_path / ".part-000004.parquet.tmp").write_bytes(b"PAR1")
    with pytest.warns(UserWarning) as caught:
        table = read_results(tmp_path)
    messages = " ".join(str(w.message) for w in caught)
    assert "part-000003.parquet: unreadable part file, ignored" in messages
    assert ".part-000004.parquet.tmp: unfinished part file" in messages
    assert table.column("run").to_pylist() == ["a0", "a1"]
    assert pq.read_table(good).num_rows == 1


def test_success_and_the_summary() -> None:
    rows = []
    for k, (r, comps, coll, energy, conv, err) in enumerate([
            (0.3, 1, 0, 0.001, 4.0, None), (0.3, 1, 0, 0.009, 6.0, None), (0.3, 1, 1, 0.001, 5.0, None),
            (0.35, 2, 0, 0.02, None, None), (0.35, 1, 0, 0.011, None, None), (0.35, None, None, None, None, "E: x")]):
        figures = None if err else dict.fromkeys(FIGURES, None) | {
            "components": comps, "collisions": coll, "deviation_energy_normalized": energy, "convergence_time": conv}
        rows.append(row(f"k{k}", k, {"r": r}, figures, err))
    table = pa.Table.from_pylist(rows, schema=schema({"r": "float"}))
    assert success(table).tolist() == [True, True, False, False, False, False]
    everything, low, high = summarise(table)
    assert everything["runs"] == 6 and everything["errors"] == 1 and everything["success_rate"] == 2 / 6
    assert (low["field"], low["value"], low["success_rate"]) == ("r", 0.3, 2 / 3)
    assert low["convergence_time_median"] == 5.0 and low["convergence_time_p90"] == 5.0
    assert low["energy_median"] == 0.001
    assert (high["value"], high["runs"], high["errors"], high["success_rate"]) == (0.35, 3, 1, 0.0)
    assert high["convergence_time_median"] is None and high["energy_median"] == 0.011
    text = table_text([everything, low, high])
    assert "never" in text and "67%" in text
