"""Sweep files: validation errors name the file and the field; runs, keys and scenarios."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from control.errors import ConfigError
from flocklab import scenario as scen
from flocklab import sweep_file
from flocklab.cli import main

QUICK = 'scenario = "paper-7"\nseeds = 2\n[set]\nsteps = 20\nvehicle.model = "integrator"\n'


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(("text", "message"), [
    ('scenario = "paper-7"\n', "field 'seeds' is missing"),
    ('scenario = "paper-7"\nseeds = 0\n', "field 'seeds' = 0 must be >= 1"),
    ('scenario = "paper-7"\nseeds = [1, 1]\n', "field 'seeds' = [1, 1] repeats a seed"),
    ('scenario = "paper-7"\nseeds = [-1]\n', "field 'seeds' = [-1] must be a number >= 1 or a list"),
    ('scenario = "paper-7"\nseeds = 2\nsweeps = 3\n', "unknown field 'sweeps'"),
    ('seeds = 2\n', "field 'scenario' is missing"),
    ('scenario = "paper-8"\nseeds = 2\n', "field 'scenario' = 'paper-8'"),
    (QUICK + "[grid]\nnsb.lambda_latice = [0.1, 0.2]\n", "field 'grid.nsb.lambda_latice' = 0.1: scenario "),
    (QUICK + "[grid]\nr = [0.2, 0.3]\n", "field 'grid.r' = 0.2: scenario field 'r' = 0.2 must exceed d = 0.25"),
    (QUICK + "[grid]\nr = 0.3\n", "field 'grid.r' = 0.3 must be a non-empty list of values"),
    (QUICK + "[grid]\nr = []\n", "field 'grid.r' = [] must be a non-empty list"),
    (QUICK + "[grid]\nr = [0.3, 0.3]\n", "field 'grid.r' = [0.3, 0.3] repeats a value"),
    (QUICK + "[grid]\nr = [0.3, 'far']\n", "field 'grid.r' mixes values of kinds float, str"),
    (QUICK + "[grid]\nseed = [1, 2]\n", "field 'grid.seed': a sweep does not set 'seed' (the seeds come from 'seeds')"),
    (QUICK + "[grid]\nsteps = [10, 20]\n", "field 'grid.steps' is also in [set]"),
    (QUICK + "[grid]\nr = [{a = 1}]\n", "field 'grid.r[0]' = {'a': 1} must be a number"),
    (QUICK + "[grid]\nd.x = [1, 2]\n", "field 'grid.d.x': 'd' is not a table of the scenario"),
    (QUICK + "[grid]\nagents = [7, 0]\n", "field 'grid.agents' = 0: scenario field 'agents' = 0 must be"),
    (QUICK + "[grid]\nagents = [7.5]\n", "field 'grid.agents' = 7.5: scenario field 'agents' = 7.5 must be of type int"),
    ('scenario = "paper-7"\nseeds = 1\n[grid]\ndim = [2, 3]\n', "field 'grid.dim' = 3: scenario field 'vehicle'"),
    ('scenario = "paper-7"\nseeds = 1\n[grid]\nvehicle.model = ["integrator", "bicycle"]\n',
     "field 'grid.vehicle.model' = 'bicycle'"),
    ("sets = 3\n" + QUICK, "field 'sets' must be an array of tables"),
    (QUICK + "[[sets]]\n", "field 'sets[0]' names no field"),
    (QUICK + "[[sets]]\nr = 0.3\n[[sets]]\nr = 0.1\n", "field 'sets[1].r' = 0.1: scenario field 'r'"),
    (QUICK.replace("steps = 20", "steps = 0"), "field 'set.steps' = 0: scenario field 'steps' = 0 must be"),
    (QUICK + "[grid]\nnoise.delay_ticks = [0, -1]\n", "field 'grid.noise.delay_ticks' = -1"),
])
def test_errors_name_the_file_and_the_field(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        sweep_file.load(str(path))
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def test_the_command_line_reports_a_bad_file_with_exit_code_2(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, QUICK + "[grid]\nr = [0.2]\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"flocklab sweep: error: {path}: field 'grid.r' = 0.2")
    assert not (tmp_path / "out").exists()


def test_grid_times_sets_times_seeds_in_the_file_order(tmp_path: Path) -> None:
    path = _write(tmp_path, QUICK + "[grid]\nr = [0.3, 0.35]\n[[sets]]\nnsb.lambda_lattice = 0.2\n"
                  "[[sets]]\nnsb.lambda_lattice = 1\nagents = 9\n")
    sweep = sweep_file.load(str(path))
    assert sweep.fields == ("r", "nsb.lambda_lattice", "agents")
    assert sweep.kinds == {"r": "float", "nsb.lambda_lattice": "float", "agents": "int"}
    assert len(sweep.runs) == 2 * 2 * 2
    assert [r.key for r in sweep.runs[:4]] == [
        "nsb.lambda_lattice=0.2;r=0.3;seed=0", "nsb.lambda_lattice=0.2;r=0.3;seed=1",
        "nsb.lambda_lattice=0.2;r=0.35;seed=0", "nsb.lambda_lattice=0.2;r=0.35;seed=1"]
    last = sweep.runs[-1]
    assert last.key == "agents=9;nsb.lambda_lattice=1.0;r=0.35;seed=1"
    assert dict(last.params) == {"nsb.lambda_lattice": 1.0, "r": 0.35, "agents": 9}
    assert last.scenario.nsb.lambda_lattice == 1.0 and last.scenario.seed == 1
    assert last.scenario.vehicle == "integrator" and last.scenario.steps == 20
    # agents acts as `flocklab sim --agents`: the start area keeps the scenario's density.
    base = scen.with_overrides(scen.load("paper-7"), steps=20, vehicle="integrator")
    assert last.scenario.start_side == scen.with_overrides(base, agents=9).start_side


def test_explicit_seeds_vectors_and_a_relative_scenario_path(tmp_path: Path) -> None:
    (tmp_path / "sc").mkdir()
    (tmp_path / "sc" / "mine.toml").write_text(scen.resolve("paper-7").read_text(encoding="utf-8"), encoding="utf-8")
    path = _write(tmp_path, 'scenario = "sc/mine.toml"\nseeds = [5, 2]\n'
                  "[grid]\nrendezvous.position = [[0.0, 0.0], [0.5, 0]]\n")
    sweep = sweep_file.load(str(path))
    assert [r.seed for r in sweep.runs] == [5, 2, 5, 2]
    assert sweep.kinds == {"rendezvous.position": "vector"}
    assert sweep.runs[2].scenario.rendezvous == (0.5, 0.0)
    assert sweep.runs[2].key == "rendezvous.position=[0.5, 0.0];seed=5"
    assert sweep.runs[0].scenario.name == "paper-7"


def test_the_fingerprint_follows_the_scenario_and_set_not_the_grid(tmp_path: Path) -> None:
    a = sweep_file.load(str(_write(tmp_path, QUICK + "[grid]\nr = [0.3]\n", "a.toml")))
    b = sweep_file.load(str(_write(tmp_path, QUICK.replace("seeds = 2", "seeds = 5") + "[grid]\nr = [0.3, 0.4]\n",
                                   "b.toml")))
    c = sweep_file.load(str(_write(tmp_path, QUICK.replace("steps = 20", "steps = 21"), "c.toml")))
    assert a.fingerprint == b.fingerprint != c.fingerprint


@pytest.mark.parametrize(("name", "runs", "fields"), [
    ("paper-30-lambda", 100, ("nsb.lambda_lattice",)),
    ("paper-30-range", 80, ("r", "vehicle.model")),
])
def test_the_shipped_sweeps_load(name: str, runs: int, fields: tuple[str, ...]) -> None:
    assert name in sweep_file.builtin_names()
    sweep = sweep_file.load(name)
    assert len(sweep.runs) == runs and sweep.fields == fields
    assert all(r.scenario.steps == 600 and r.scenario.agents == 30 for r in sweep.runs)


def test_the_command_line_starts_without_dask() -> None:
    code = ("import sys; from flocklab.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('dask', 'distributed', 'flocklab.sweep_file', 'flocklab.sweep_run') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_a_results_folder_of_another_sweep_is_refused_before_any_cluster(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from flocklab.sweep_results import write_manifest

    path = _write(tmp_path, QUICK)
    (tmp_path / "out").mkdir()
    write_manifest(tmp_path / "out", {"name": "other", "fingerprint": "0123"})
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"flocklab sweep: error: --out: {tmp_path / 'out'}: holds the results of another sweep ('other'")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--dry-run", "--overwrite"]) == 0
    assert capsys.readouterr().out.endswith(f"2 to run into {tmp_path / 'out'}\n")
