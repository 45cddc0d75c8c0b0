"""Experiment files: every shipped example loads, every broken file names the file and the field,
and mutated or arbitrary input only ever gives the loader's own error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flocklab.experiment import Experiment, ExperimentError
from flocklab.experiment_file import builtin_experiments, load_experiment

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "flocklab" / "experiments"


@pytest.fixture
def lab_copy(tmp_path: Path) -> Path:
    """A copy of the lab template with its placeholder calibrations and its marker file."""
    folder = tmp_path / "experiments"
    shutil.copytree(EXPERIMENTS / "lab-7", folder / "lab-7")
    shutil.copy(EXPERIMENTS / "lab-7.toml", folder / "lab.toml")
    (tmp_path / "configs").mkdir()
    shutil.copy(ROOT / "flocklab" / "configs" / "markers-7.toml", tmp_path / "configs" / "markers-7.toml")
    return folder / "lab.toml"


@pytest.mark.parametrize("name", builtin_experiments())
def test_every_shipped_example_loads(name: str) -> None:
    exp = load_experiment(name)
    assert isinstance(exp, Experiment) and exp.name == name
    assert exp.controller.nsb.lambda_lattice == 0.3 and exp.controller.nsb.lambda_rendezvous == 0.5
    assert (exp.controller.d, exp.controller.r) == (0.25, 0.30)
    assert (exp.rates.vision, exp.rates.commands) == (0.1, 0.08)
    assert set(exp.robot_ids.tolist()) <= set(exp.markers.ids.tolist())
    json.dumps(exp.to_dict(), allow_nan=False)
    assert exp.describe().startswith(f"experiment {name}")


def test_the_examples_are_the_paper_s_experiments() -> None:
    assert {"lab-7", "demo-7", "demo-30", "demo-obstacle", "demo-moving"} <= set(builtin_experiments())
    lab, demo = load_experiment("lab-7"), load_experiment("demo-7")
    assert lab.robot_kind == "port" and lab.ports == tuple(f"/dev/rfcomm{k}" for k in range(7))
    assert [c.source for c in lab.cameras] == ["device", "device"]
    assert all(c.calibration is not None for c in lab.cameras) and lab.duration is None
    assert demo.robot_kind == "emulated" and demo.robot_ids.tolist() == lab.robot_ids.tolist()
    assert demo.controller == lab.controller and demo.rendezvous == lab.rendezvous
    assert len(load_experiment("demo-30").robots) == 30
    ob = load_experiment("demo-obstacle").obstacles
    assert len(ob) == 1 and load_experiment("demo-obstacle").mission().obstacles.clearance[0] == pytest.approx(ob[0].radius + ob[0].margin)
    assert load_experiment("demo-moving").rendezvous_velocity is not None


# Each edit of the lab template gives an error naming this field.
BROKEN = [
    (("port = \"/dev/rfcomm2\"", "port = 3"), "robots[2].port"),
    (("port = \"/dev/rfcomm2\"", "port = \"/dev/rfcomm1\""), "robots[2].port"),
    (("id = 3\n", "id = 2\n"), "robots[2].id"),
    (("id = 7\n", "id = 9\n"), "markers.file"),
    (("port = \"/dev/rfcomm6\"", "port = \"/dev/rfcomm6\"\nemulated = true"), "robots[6]"),
    (("port = \"/dev/rfcomm6\"", "prot = \"/dev/rfcomm6\""), "robots[6].prot"),
    (("calibration = \"lab-7/cam1.yaml\"\n", ""), "cameras[1].calibration"),
    (("calibration = \"lab-7/cam1.yaml\"", "calibration = \"lab-7/nope.yaml\""), "cameras[1].calibration"),
    (("device = 1\n", "device = -1\n"), "cameras[1].device"),
    (("device = 1\n", "device = 1\nfile = \"x\"\n"), "cameras[1]"),
    (("name = \"cam1\"", "name = \"cam0\""), "cameras[1].name"),
    (("latency_s = 0.03\n\n[markers]", "latency_s = nan\n\n[markers]"), "cameras[1].latency_s"),
    (("vision = 0.1 ", "vision = -0.1 "), "rates.vision"),
    (("commands = 0.08 ", "commands = nan "), "rates.commands"),
    (("stale_after = 0.3 ", "stale_after = 0.05 "), "rates.stale_after"),
    (("vision = 0.1 ", "vison = 0.1 "), "rates.vison"),
    (("lambda_lattice = 0.3", "lambda_lattice = -0.3"), "lambda_lattice"),
    (("lambda_lattice = 0.3", "lambda_latice = 0.3"), "controller.nsb.lambda_latice"),
    (("kind = \"nsb\"", "kind = \"pid\""), "controller.kind"),
    (("r = 0.30 ", "r = 0.20 "), "'r'"),
    (("mode = \"look-ahead\"", "mode = \"sideways\""), "controller.heading.mode"),
    (("position = [0.0, 0.0]", "position = [0.0]"), "rendezvous.position"),
    (("# [[obstacles]]\n# centre = [0.4, 0.0]    # m\n# radius = 0.05 ",
      "[[obstacles]]\ncentre = [0.4, 0.0]\nradius = -0.05 "), "obstacles[0].radius"),
    (("max_speed = 0.40 ", "max_speed = \"fast\" "), "limits.max_speed"),
    (("max_speed = 0.40 ", "max_speed = 0.0 "), "limits"),
    (("baudrate = 9600", "baudrate = 9601"), "serial.baudrate"),
    (("terminator = \"CR\"", "terminator = \"NUL\""), "serial.terminator"),
    (("retries = 2", "retries = -1"), "retries"),
    (("watchdog_timeout = 0.5 ", "watchdog_timeout = 0.01 "), "watchdog_timeout"),
    (("frames_every = 5", "frames_every = -5"), "recording.frames_every"),
    (("duration = \"none\"", "duration = 0"), "experiment.duration"),
    (("duration = \"none\"", "duration = \"forever\""), "experiment.duration"),
    (("seed = 0", "seed = 1.5"), "experiment.seed"),
    (("[experiment]", "[experiment]\ncolour = 1"), "experiment.colour"),
    (("[rates]", "[timing]"), "timing"),
    (("file = \"../configs/markers-7.toml\"", "file = \"../configs/none.toml\""), "markers.file"),
    (("# [viewer]\n# spawn = true ", "[viewer]\nspawn = true\nserve = true\n# "), "viewer"),
    (("[[cameras]]\nname = \"cam0\"", "[[cameras]]\nname = \"cam0\"\nsynthetic = true"), "cameras[0]"),
    (("seed = 0", "seed = [0"), "TOML"),
    (("silence = 0.25 ", "silence = 0.01 "), "guardian"),
    (("enabled = true\nsilence", "enabled = 1\nsilence"), "guardian.enabled"),
    (("silence = 0.25 ", "silense = 0.25 "), "guardian.silense"),
]


@pytest.mark.parametrize(("edit", "field"), BROKEN, ids=[f for _, f in BROKEN])
def test_broken_files_name_the_file_and_the_field(edit: tuple[str, str], field: str, lab_copy: Path) -> None:
    text = lab_copy.read_text()
    assert edit[0] in text, edit[0]
    lab_copy.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(ExperimentError) as info:
        load_experiment(lab_copy)
    message = str(info.value)
    assert message.startswith(f"{lab_copy}: ") and field in message, message
    assert "\n" not in message


def test_the_copied_template_loads_and_anchors_paths_at_its_folder(lab_copy: Path) -> None:
    exp = load_experiment(lab_copy)
    assert exp.cameras[0].calibration == lab_copy.parent / "lab-7" / "cam0.yaml"
    assert exp.markers_file == lab_copy.parent.parent / "configs" / "markers-7.toml"


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[[cameras]]\nsynthetic = true\n", "robots"),
        ("[[robots]]\nid = 1\nemulated = true\n", "cameras"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nid = 1\nport = \"/dev/ttyS0\"\n", "cameras"),
        ("[[cameras]]\nname = \"top\"\nsynthetic = true\n[[robots]]\nid = 1\nemulated = true\n", "cameras[0].calibration"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nids = [1, 31]\nemulated = true\n", "markers"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nids = [1, 2, 1]\nemulated = true\n", "robots[0].ids[2]"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nids = [1, 2]\nport = \"/dev/ttyS0\"\n", "robots[0].ids"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nid = 1\nemulated = true\n[[robots]]\nid = 2\nsimulated = true\n",
         "robots[1].simulated"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nid = 1\nemulated = false\n", "robots[0].emulated"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nid = 1\nemulated = true\n[start]\nreach = 0.5\n", "start.reach"),
        ("[[cameras]]\ndevice = 0\ncalibration = \"c.yaml\"\n[[robots]]\nid = 1\nport = \"/dev/ttyS0\"\n",
         "cameras[0].calibration"),
        ("[[cameras]]\nsynthetic = true\n[[robots]]\nid = 1\nemulated = true\n[guardian]\nenabled = true\n",
         "guardian.enabled"),
    ],
)
def test_inconsistent_experiments_are_refused(text: str, field: str, tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    path.write_text(text)
    with pytest.raises(ExperimentError) as info:
        load_experiment(path)
    assert str(info.value).startswith(f"{path}: ") and field in str(info.value), str(info.value)


def test_a_missing_file_is_named() -> None:
    with pytest.raises(ExperimentError, match="no-such-experiment"):
        load_experiment("no-such-experiment")


LAB_LINES = (EXPERIMENTS / "lab-7.toml").read_text().splitlines(keepends=True)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_files_only_give_the_loader_s_error(data: st.DataObject, lab_copy: Path) -> None:
    lines = list(LAB_LINES)
    for _ in range(data.draw(st.integers(1, 4))):
        k = data.draw(st.integers(0, len(lines) - 1))
        action = data.draw(st.sampled_from(["drop", "dup", "edit"]))
        if action == "drop":
            del lines[k]
        elif action == "dup":
            lines.insert(k, lines[k])
        else:
            line = lines[k]
            j = data.draw(st.integers(0, max(0, len(line) - 1)))
            lines[k] = line[:j] + data.draw(st.text(max_size=4)) + line[j + 1:]
        if not lines:
            break
    lab_copy.write_text("".join(lines))
    try:
        load_experiment(lab_copy)
    except ExperimentError as exc:
        assert str(exc).startswith(f"{lab_copy}: ")


@settings(max_examples=60, deadline=None)
@given(blob=st.binary(max_size=300))
def test_arbitrary_bytes_only_give_the_loader_s_error(blob: bytes, tmp_path_factory: pytest.TempPathFactory) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "x.toml"
    path.write_bytes(blob)
    with pytest.raises(ExperimentError):
        load_experiment(path)


def test_robots_on_ports_get_a_guardian_by_default_and_emulated_ones_none(lab_copy: Path) -> None:
    from robots.guardian import GuardianConfig

    assert load_experiment(lab_copy).fleet.guardian == GuardianConfig(silence=0.25)
    lab_copy.write_text(lab_copy.read_text().replace("enabled = true\nsilence", "enabled = false\nsilence", 1))
    assert load_experiment(lab_copy).fleet.guardian is None
    for name in builtin_experiments():
        if name.startswith("demo"):
            assert load_experiment(name).fleet.guardian is None, name
