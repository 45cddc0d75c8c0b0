"""``flocklab calibrate``: every step end to end on synthetic images written to files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration import synthetic as syn
from calibration.boards import Board, floor_board_pose
from calibration.camera import CameraModel, look_at
from calibration.colour_regions import CircleRegion, save_regions
from calibration.colours import load_colours
from calibration.files import load_camera, load_camera_with_meta, save_camera
from calibration.fiducials import save_survey
from flocklab.cli import main

SIZE = (640, 480)
K = np.array([[520.0, 0.0, 322.0], [0.0, 521.0, 238.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.18, 0.06, 0.0004, -0.0003, -0.01])
LENS = CameraModel(K, DIST, SIZE, name="cam0")
BOARD = Board("charuco", 8, 6, 0.03)
BOARD_ARGS = ["--pattern", "charuco", "--size", "8x6", "--spacing", "30"]
CAMS = (
    look_at(K, DIST, SIZE, eye=(0.5, 0.5, 1.3), target=(0.55, 0.5, 0.0), name="cam0"),
    look_at(K, DIST, SIZE, eye=(1.2, 0.5, 1.3), target=(1.15, 0.52, 0.0), name="cam1"),
)
SURVEY = syn.marker_grid((0.0, 1.7), (0.0, 1.0), 0.3, 0.09)


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("calib")
    views = root / "views"
    views.mkdir()
    for i, pose in enumerate(syn.random_board_poses(BOARD, LENS, 10, rng=4, partial=True, fill=(0.4, 0.8))):
        img = syn.render_board(BOARD, LENS, pose, blur_sigma=0.7, noise_sigma=2.0, rng=i, supersample=2)
        cv2.imwrite(str(views / f"view{i:02d}.png"), img)
    for cam in CAMS:
        img = syn.render_floor(SURVEY, cam, texel=0.001, blur_sigma=0.6, noise_sigma=2.0, rng=1, supersample=2)
        cv2.imwrite(str(root / f"floor-{cam.name}.png"), img)
        save_camera(root / f"{cam.name}-lens.yaml", CameraModel(cam.K, cam.dist, SIZE, name=cam.name))
    save_survey(root / "survey.toml", SURVEY)
    return {"root": root, "views": views}


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_intrinsics_from_a_folder(scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cam0.yaml"
    annotate = tmp_path / "seen"
    summary = run_json(["calibrate", "intrinsics", str(scene["views"]), *BOARD_ARGS, "-o", str(out),
                        "--annotate", str(annotate), "--json"], capsys)
    for key in ("rms", "fx", "fy", "cx", "cy", "dist", "views_total", "views_used"):
        assert key in summary
    assert summary["views_total"] == 10 and summary["views_used"] >= 9
    assert summary["fx"] == pytest.approx(K[0, 0], rel=0.005)
    assert len(summary["dist"]) == 5
    assert len(list(annotate.glob("*.png"))) == 10
    model, meta = load_camera_with_meta(out, image_size=SIZE)
    assert model.name == "cam0" and model.fx == pytest.approx(summary["fx"])
    assert meta.rms_px == pytest.approx(summary["rms"]) and meta.board is not None


def test_intrinsics_text_report_and_constraints(scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = sorted(str(p) for p in scene["views"].glob("*.png"))
    out = tmp_path / "c.yaml"
    assert main(["calibrate", "intrinsics", *files, *BOARD_ARGS, "-o", str(out), "--fix-aspect-ratio",
                 "--fix-principal-point", "--zero-tangent-dist", "--radial", "2", "--name", "left"]) == 0
    text = capsys.readouterr().out
    assert "rms" in text and "fx fy" in text and f"wrote        {out}" in text
    model, meta = load_camera_with_meta(out)
    assert model.name == "left" and model.fx == model.fy
    assert (model.cx, model.cy) == ((SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2)
    assert np.all(model.dist[2:] == 0)
    assert set(meta.flags) >= {"fix_aspect_ratio", "fix_principal_point", "zero_tangent_dist", "radial_2"}


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--size", "8by6"], "--size"),
        (["--radial", "9"], "--radial"),
        (["--reject-points", "0.5"], "--reject-points"),
        (["--fix-principal-point", "a,b"], "--fix-principal-point"),
        (["--pattern", "charuco", "--marker", "40"], "marker"),
    ],
)
def test_intrinsics_bad_options_exit_2_naming_the_option(
    scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    argv = ["calibrate", "intrinsics", str(scene["views"]), *BOARD_ARGS, "-o", str(tmp_path / "x.yaml"), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.yaml").exists()


def test_intrinsics_bad_inputs_name_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "intrinsics", str(tmp_path / "nowhere"), *BOARD_ARGS, "-o", str(tmp_path / "x.yaml")]) == 2
    assert "nowhere" in capsys.readouterr().err
    blank = tmp_path / "blank"
    blank.mkdir()
    for i in range(3):
        cv2.imwrite(str(blank / f"b{i}.png"), np.full((48, 64), 100, np.uint8))
    assert main(["calibrate", "intrinsics", str(blank), *BOARD_ARGS, "-o", str(tmp_path / "x.yaml")]) == 2
    assert "at least 4 views" in capsys.readouterr().err
    (blank / "broken.png").write_bytes(b"\x89PNG broken")
    assert main(["calibrate", "intrinsics", str(blank), *BOARD_ARGS, "-o", str(tmp_path / "x.yaml")]) == 2
    assert "broken.png" in capsys.readouterr().err


def test_extrinsics_from_floor_markers_then_check(scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = scene["root"]
    posed = []
    for cam in CAMS:
        out = tmp_path / f"{cam.name}.yaml"
        summary = run_json(["calibrate", "extrinsics", str(root / f"{cam.name}-lens.yaml"), str(root / f"floor-{cam.name}.png"),
                            "--markers", str(root / "survey.toml"), "-o", str(out), "--json"], capsys)
        assert summary["held_out_points"] > 0 and summary["held_out_rms_mm"] < 1.0
        model, meta = load_camera_with_meta(out)
        assert model.has_extrinsics and model.name == cam.name
        assert np.linalg.norm(model.center - cam.center) < 0.003
        assert meta.extrinsics_board is not None and meta.extrinsics_board.pattern == "aruco"
        assert len(meta.floor_errors_m) == summary["held_out_points"]
        posed.append(out)
    # one camera: residuals and floor errors per image
    one = run_json(["calibrate", "check", str(posed[0]), str(root / "floor-cam0.png"), "--markers", str(root / "survey.toml"),
                    "--json"], capsys)
    assert one["images"][0]["rms"] < 0.2 and one["images"][0]["floor_max_mm"] < 1.5 and one["agreement"] == []
    # two cameras: the pair's agreement on the floor
    two = run_json(["calibrate", "check", str(posed[0]), str(posed[1]), str(root / "floor-cam0.png"),
                    str(root / "floor-cam1.png"), "--markers", str(root / "survey.toml"), "--json"], capsys)
    assert [e["camera"] for e in two["images"]] == ["cam0", "cam1"]
    assert two["agreement"][0]["points"] >= 8 and two["agreement"][0]["max_mm"] < 1.5
    assert main(["calibrate", "check", str(posed[0]), str(posed[1]), str(root / "floor-cam0.png"),
                 str(root / "floor-cam1.png"), "--markers", str(root / "survey.toml")]) == 0
    assert "agreement    floor-cam0.png + floor-cam1.png" in capsys.readouterr().out


def test_extrinsics_errors(scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = scene["root"]
    lens, floor = str(root / "cam0-lens.yaml"), str(root / "floor-cam0.png")
    assert main(["calibrate", "extrinsics", lens, floor, "-o", str(tmp_path / "o.yaml")]) == 2
    assert "--markers" in capsys.readouterr().err
    bad = tmp_path / "survey.toml"
    bad.write_text("[[marker]]\nid = 1\nx_mm = 0\n")
    assert main(["calibrate", "extrinsics", lens, floor, "--markers", str(bad), "-o", str(tmp_path / "o.yaml")]) == 2
    err = capsys.readouterr().err
    assert "survey.toml" in err and "marker[0]" in err
    corrupt = tmp_path / "cam.yaml"
    corrupt.write_text("%YAML:1.0\n---\nimage_width: 640\n")
    assert main(["calibrate", "extrinsics", str(corrupt), floor, "--markers", str(root / "survey.toml"),
                 "-o", str(tmp_path / "o.yaml")]) == 2
    assert "cam.yaml" in capsys.readouterr().err
    assert main(["calibrate", "extrinsics", lens, floor, "--board-pose", "1,2", *BOARD_ARGS, "-o", str(tmp_path / "o.yaml")]) == 2
    assert "--board-pose" in capsys.readouterr().err


def test_extrinsics_from_a_floor_board(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    board = Board("charuco", 7, 5, 0.06)
    pose = floor_board_pose(0.35, 0.3, 0.0)
    img = syn.render_board(board, CAMS[0], pose, blur_sigma=0.6, noise_sigma=2.0, rng=2, supersample=2)
    cv2.imwrite(str(tmp_path / "board.png"), img)
    save_camera(tmp_path / "lens.yaml", LENS)
    summary = run_json(["calibrate", "extrinsics", str(tmp_path / "lens.yaml"), str(tmp_path / "board.png"),
                        "--board-pose", "350,300,0", "--pattern", "charuco", "--size", "7x5", "--spacing", "60",
                        "-o", str(tmp_path / "posed.yaml"), "--json"], capsys)
    assert summary["held_out_rms_mm"] < 1.0
    assert np.linalg.norm(load_camera(tmp_path / "posed.yaml").center - CAMS[0].center) < 0.02


def test_colours_from_regions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    img = np.full((120, 200, 3), (90, 90, 90), np.uint8)
    colours = {"red": (30, 30, 220), "green": (40, 200, 40), "blue": (210, 60, 30)}
    centres = {"red": (40, 60), "green": (100, 60), "blue": (160, 60)}
    for name, bgr in colours.items():
        cv2.circle(img, centres[name], 12, bgr, -1)
    cv2.imwrite(str(tmp_path / "frame.png"), img)
    regions = tmp_path / "regions.toml"
    regions.write_text("[regions]\n" + "".join(f'{n} = ["circle:{c[0]},{c[1]},10"]\n' for n, c in centres.items()))
    summary = run_json(["calibrate", "colours", str(tmp_path / "frame.png"), "--regions", str(regions),
                        "-o", str(tmp_path / "colours.toml"), "--json"], capsys)
    assert set(summary["colours"]) == set(colours) and summary["min_margin"] > 10
    assert set(load_colours(tmp_path / "colours.toml")) == set(colours)
    regions.write_text('[regions]\nred = ["ellipse:1,2"]\n')
    assert main(["calibrate", "colours", str(tmp_path / "frame.png"), "--regions", str(regions),
                 "-o", str(tmp_path / "c.toml")]) == 2
    assert "regions.red" in capsys.readouterr().err
    save_regions(regions, {n: [CircleRegion(float(c[0]), float(c[1]), 10.0)] for n, c in centres.items()})
    unwritable = tmp_path / "no-such-dir" / "c.toml"
    assert main(["calibrate", "colours", str(tmp_path / "frame.png"), "--regions", str(regions),
                 "-o", str(unwritable)]) == 2
    err = capsys.readouterr().err
    assert "-o" in err and str(unwritable) in err and "cannot be written" in err


def test_unwritable_output_names_the_option_and_file(scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = scene["root"]
    out = tmp_path / "no-such-dir" / "posed.yaml"
    assert main(["calibrate", "extrinsics", str(root / "cam0-lens.yaml"), str(root / "floor-cam0.png"),
                 "--markers", str(root / "survey.toml"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "-o" in err and str(out) in err and "cannot be written" in err


def test_check_argument_errors(scene: dict, capsys: pytest.CaptureFixture[str]) -> None:
    root = scene["root"]
    lens = str(root / "cam0-lens.yaml")
    floor = str(root / "floor-cam0.png")
    survey = ["--markers", str(root / "survey.toml")]
    for argv, word in (
        ([lens, *survey], "at least one image"),
        ([floor, lens, *survey], "calibration files first"),
        ([lens, lens, floor, *survey], "pairs"),
        ([lens, floor], "--markers"),
    ):
        assert main(["calibrate", "check", *argv]) == 2
        assert word in capsys.readouterr().err


def test_console_script_runs_calibrate(scene: dict, tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("flocklab")
    done = subprocess.run(
        [str(exe), "calibrate", "intrinsics", str(scene["views"]), *BOARD_ARGS, "-o", str(tmp_path / "c.yaml"), "--json"],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["views_total"] == 10
    assert done.stderr == ""  # no progress bar on a pipe; warnings only when there are some


def test_intrinsics_from_a_video_read_like_a_live_camera(scene: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    video = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, SIZE)
    assert writer.isOpened()
    for path in sorted(scene["views"].glob("*.png")):
        frame = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR)
        writer.write(frame)
        writer.write(np.full_like(frame, 90))  # the operator moving the board: no board in view
    writer.release()
    out = tmp_path / "cam.yaml"
    summary = run_json(["calibrate", "intrinsics", str(video), *BOARD_ARGS, "--views", "8", "--interval", "0",
                        "-o", str(out), "--json"], capsys)
    assert summary["views_used"] + len(summary["rejected"]) == 8
    assert summary["views_total"] == 15  # frames grabbed until the 8th view with the board
    assert all(v.startswith("board.avi frame ") for v in summary["views"])
    assert summary["fx"] == pytest.approx(K[0, 0], rel=0.01)  # MJPEG costs some accuracy
    assert main(["calibrate", "intrinsics", str(tmp_path / "none.avi"), *BOARD_ARGS, "-o", str(out)]) == 2
    assert "none.avi" in capsys.readouterr().err


@pytest.mark.parametrize("top", ["card", "green board"])
def test_colours_check_the_robot_top_under_the_discs(tmp_path: Path, capsys: pytest.CaptureFixture[str], top: str) -> None:
    from vision.degrade import Degradations
    from vision.markers import default_markers
    from vision.render import ROBOT_TOP_BGR, Renderer
    from vision.rig import synthetic_rig
    from vision.scene import Scene

    markers = default_markers(6)
    board = (50, 140, 40)  # a Khepera's green circuit board: saturated, near the green marker hue
    renderer = Renderer(markers, robot_top_bgr=ROBOT_TOP_BGR if top == "card" else board, rng=1)
    cam = synthetic_rig()[0]
    xy = np.array([[-0.6, -0.25], [-0.45, 0.0], [-0.6, 0.25], [-0.25, -0.25], [-0.1, 0.0], [-0.25, 0.25]])
    world = Scene(0.0, markers.ids, xy, np.zeros(6))
    frame = renderer.render(cam, world, Degradations.realistic(), 1)
    image = tmp_path / "top.png"
    cv2.imwrite(str(image), frame.image)
    radius = 0.5 * markers.body_diameter_m / float(cam.pixel_footprint(np.array([[-0.4, 0.0, markers.height_m]]))[0])
    regions = {markers.spec(int(i)).body: [CircleRegion(float(u), float(v), 0.8 * radius)]
               for i, (u, v) in zip(frame.truth.ids, frame.truth.body_px, strict=True)}
    save_regions(tmp_path / "regions.toml", regions)
    summary = run_json(["calibrate", "colours", str(image), "--regions", str(tmp_path / "regions.toml"),
                        "-o", str(tmp_path / "colours.toml"), "--json"], capsys)
    tops = [w for w in summary["warnings"] if "robot top" in w]
    if top == "card":
        assert tops == []
        return
    assert len(tops) >= 5  # every robot's top but perhaps the green disc's own
    assert all(str(image) in w and "neutral card" in w and "circle:" in w for w in tops)
    assert any("red disc" in w for w in tops)
