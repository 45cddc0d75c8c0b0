"""``flocklab sim``: JSON output, summary, overrides, and errors naming the option or field."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from flocklab.cli import main

REPO = Path(__file__).resolve().parent.parent
KEYS = {"deviation_energy", "deviation_energy_normalized", "delta", "edges", "components", "min_distance",
        "convergence_time", "steps", "wall_time", "collisions", "centroid_to_rendezvous", "scenario",
        "agents", "seed", "connected_time"}


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert main(["sim", *argv, "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    return json.loads(out)


def test_json_has_the_required_keys_in_si_units(capsys: pytest.CaptureFixture[str]) -> None:
    data = run_json(capsys, "paper-7", "--steps", "300")
    assert KEYS <= set(data)
    assert data["scenario"] == "paper-7" and data["agents"] == 7 and data["steps"] == 300
    assert data["deviation_energy_normalized"] == pytest.approx(data["deviation_energy"] / 0.25**2)
    assert data["components"] == 1 and data["collisions"] == 0
    assert 0.07 <= data["min_distance"] < 1.0  # metres
    assert data["delta"] < 0.05 and data["sim_time"] == pytest.approx(29.9)


def test_same_seed_same_figures_other_seed_other_start(capsys: pytest.CaptureFixture[str]) -> None:
    a = run_json(capsys, "paper-7", "--steps", "50", "--seed", "4", "--noise")
    b = run_json(capsys, "paper-7", "--steps", "50", "--seed", "4", "--noise")
    c = run_json(capsys, "paper-7", "--steps", "50", "--seed", "5", "--noise")
    for key in ("deviation_energy", "delta", "edges", "min_distance", "centroid_to_rendezvous"):
        assert a[key] == b[key]
    assert a["deviation_energy"] != c["deviation_energy"]


def test_overrides(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    data = run_json(capsys, "paper-7", "--agents", "12", "--vehicle", "integrator", "--dim", "3",
                    "--controller", "olfati", "--steps", "20", "--dt", "0.05", "--rendezvous", "0,0,0.5")
    assert (data["agents"], data["dim"], data["vehicle"], data["controller"]) == (12, 3, "integrator", "olfati")
    assert data["dt"] == 0.05 and data["steps"] == 20
    free = run_json(capsys, "paper-7", "--rendezvous", "none", "--steps", "10")
    assert free["centroid_to_rendezvous"] is None
    moving = run_json(capsys, "paper-7", "--moving-rendezvous", "0.01,0", "--obstacle", "0.5,0.5,0.05",
                      "--obstacle=-0.5,0.5,0.05", "--steps", "10", "--delay", "2")
    assert moving["steps"] == 10
    prompt = run_json(capsys, "paper-7", "--steps", "40")
    delayed = run_json(capsys, "paper-7", "--steps", "40", "--delay", "3")
    assert delayed["deviation_energy"] != prompt["deviation_energy"]  # the delay acts without --noise


def test_a_copied_and_edited_scenario_file_runs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    text = (REPO / "flocklab" / "scenarios" / "paper-7.toml").read_text()
    path = tmp_path / "mine.toml"
    path.write_text(text.replace('name = "paper-7"', 'name = "mine"').replace("agents = 7", "agents = 4"))
    data = run_json(capsys, str(path), "--steps", "10")
    assert data["scenario"] == "mine" and data["agents"] == 4


def test_human_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "paper-7", "--steps", "100"]) == 0
    out = capsys.readouterr().out
    for word in ("E/d^2", "lattice tolerance", "components", "minimum distance", "convergence time",
                 "wall time"):
        assert word in out


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["nope"], "nope"),
        (["paper-7", "--agents", "0"], "--agents"),
        (["paper-7", "--steps", "0"], "--steps"),
        (["paper-7", "--dt", "-0.1"], "--dt"),
        (["paper-7", "--rendezvous", "1,2,3"], "--rendezvous"),
        (["paper-7", "--rendezvous", "a,b"], "--rendezvous"),
        (["paper-7", "--rendezvous", "none", "--moving-rendezvous", "0.1,0"], "--moving-rendezvous"),
        (["paper-7", "--moving-rendezvous", "0.1"], "--moving-rendezvous"),
        (["paper-7", "--obstacle", "1,2"], "--obstacle"),
        (["paper-7", "--obstacle", "1,2,-1"], "--obstacle"),
        (["paper-7", "--dim", "3"], "--vehicle"),
        (["paper-7", "--delay", "-1"], "--delay"),
    ],
)
def test_bad_options_exit_2_naming_the_option(argv: list[str], named: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", *argv]) == 2
    err = capsys.readouterr().err
    assert named in err and err.count("\n") == 1


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (("agents = 7", "agents = -3"), "agents"),
        (("d = 0.25 ", "d = 0.5 "), "'r'"),
        (("lambda_lattice = 0.3", "lambda_lattice = -1.0"), "lambda_lattice"),
        (("heading = \"look-ahead\"", "heading = \"sideways\""), "vehicle.heading"),
        (("max_speed = 0.40", "max_speed = \"fast\""), "vehicle.max_speed"),
        (("[noise]", "[noise]\ncolour = 3"), "noise.colour"),
        (("c1 = 0.3", "c1 = 0.3\nd = 0.3"), "olfati.d"),
        (("position = [0.0, 0.0]", "position = [0.0]"), "rendezvous.position"),
        (("steps = 600", "steps = [1"), "TOML"),
        (("side = 0.7 ", "side = 0.1 "), "start.side"),
        (("# reach = 0.27 ", "reach = 0.5 "), "start.reach"),
    ],
)
def test_bad_scenario_files_exit_2_naming_file_and_field(
    edit: tuple[str, str], field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (REPO / "flocklab" / "scenarios" / "paper-7.toml").read_text()
    assert edit[0] in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(edit[0], edit[1], 1))
    assert main(["sim", str(path)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and field in err


def test_console_script_runs_the_ci_job() -> None:
    """CI's bounded main job, through the installed console script."""
    exe = Path(sys.executable).with_name("flocklab")
    done = subprocess.run([str(exe), "sim", "paper-7", "--steps", "300"], capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert "E/d^2" in done.stdout and done.stderr == ""


def test_sim_sends_its_run_to_the_viewer_as_a_replay_would(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """``--save`` without ``--record``: the run is recorded to a temporary log and exported."""
    from rerun.chunk import RrdReader

    from recordings import rerun_layout as L

    out = tmp_path / "sim.rrd"
    data = run_json(capsys, "paper-7", "--steps", "12", "--save", str(out))
    assert data["steps"] == 12
    entities = {c.entity_path for c in RrdReader(out).stream().collect().stream()}
    assert {L.ROBOTS, L.EDGES, L.RENDEZVOUS, L.ENERGY} <= entities
    assert main(["sim", "paper-7", "--steps", "2", "--save", str(out)]) == 2  # never replaced unasked
    assert "exists" in capsys.readouterr().err
    assert main(["sim", "paper-7", "--steps", "2", "--save", str(out), "--overwrite"]) == 0
