"""``flocklab calibrate``: camera intrinsics, a camera's pose on the floor, two cameras' relative
pose, marker colours, and checks of calibrations on new images.

Sub-commands::

    flocklab calibrate intrinsics IMAGES_OR_CAMERA --pattern P --size WxH --spacing MM -o cam0.yaml
    flocklab calibrate extrinsics cam0.yaml IMAGE (--markers survey.toml | --board-pose X,Y,YAW ...) -o cam0.yaml
    flocklab calibrate stereo cam0.yaml cam1.yaml --images0 ... --images1 ... --pattern ... -o cam1.yaml
    flocklab calibrate colours IMAGE --regions regions.toml -o colours.toml
    flocklab calibrate check cam0.yaml [cam1.yaml] IMAGE... (--markers survey.toml | --pattern ...)

Lengths on the command line are millimetres (``--spacing``, ``--marker``, ``--board-pose``);
files and JSON output are in metres and pixels unless a key says ``_mm``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from calibration.boards import BOARD_KINDS
from flocklab.commands import add_command
from flocklab.commands._calibrate_steps import (
    run_check,
    run_colours,
    run_export,
    run_extrinsics,
    run_intrinsics,
    run_stereo,
)

def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``calibrate`` sub-command and its own sub-commands."""
    parser = add_command(
        subparsers, "calibrate",
        description="Camera calibration for the lab: intrinsics from board images or a live camera, "
        "each camera's pose in the world frame from surveyed floor markers or a floor board, the "
        "relative pose of two cameras, marker colour thresholds, and checks on new images.",
    )
    sub = parser.add_subparsers(dest="calibrate_command", metavar="STEP", required=True)

    p = sub.add_parser("intrinsics", help="intrinsics from board images, a folder, a live camera or a video",
                       description="Calibrate a camera's intrinsics from views of a board.")
    p.add_argument("source", nargs="+", metavar="IMAGES_OR_CAMERA",
                   help="image files, a folder of images, a camera index (e.g. 0) for a live camera, "
                   "or a video file (.avi, .mp4, ...) read like a live camera")
    _board_options(p, required=True)
    p.add_argument("-o", "--output", required=True, metavar="CAM.yaml", help="calibration file to write")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--name", help="camera name stored in the file (default: the output file's stem)")
    p.add_argument("--fix-aspect-ratio", action="store_true", help="keep fx/fy fixed (at 1)")
    p.add_argument("--fix-principal-point", nargs="?", const="centre", metavar="CX,CY",
                   help="fix the principal point: at the image centre ((w-1)/2, (h-1)/2 with the "
                   "top-left pixel's centre at 0,0), or at CX,CY pixels")
    p.add_argument("--zero-tangent-dist", action="store_true", help="no tangential distortion (p1 = p2 = 0)")
    p.add_argument("--radial", type=int, default=3, metavar="N",
                   help="number of radial distortion terms, 0-6 (4 or more: rational model); default 3")
    p.add_argument("--outlier-factor", type=float, default=3.0, metavar="F",
                   help="reject views whose RMS exceeds F times the median of the others (default 3)")
    p.add_argument("--reject-points", type=float, metavar="F",
                   help="also drop single points whose residual exceeds F times the RMS (e.g. 5), then recalibrate")
    p.add_argument("--annotate", metavar="DIR", help="write every image with its detection drawn into DIR")
    p.add_argument("--views", type=int, default=20, metavar="N",
                   help="live camera or video: number of views with the board to collect (default 20)")
    p.add_argument("--interval", type=float, default=1.0, metavar="S",
                   help="live camera or video: seconds between kept views, to move the board (default 1)")
    _json_and_handler(p, run_intrinsics)

    p = sub.add_parser("extrinsics", help="a camera's pose in the world frame from floor markers or a floor board",
                       description="Fit a camera's pose from surveyed ArUco markers (or a ChArUco board) "
                       "lying on the floor, report the error on held-out floor points, and write the "
                       "calibration file with the pose.")
    p.add_argument("calibration", metavar="CAM.yaml", help="the camera's intrinsic calibration file")
    p.add_argument("image", metavar="IMAGE", help="an image of the floor from this camera")
    p.add_argument("--markers", metavar="SURVEY.toml", help="survey file of the floor markers (ids, centres, size)")
    p.add_argument("--board-pose", metavar="X,Y,YAW",
                   help="a ChArUco board lies face up on the floor: its origin at X,Y mm, its x axis at "
                   "YAW degrees from world +X (give the board with --pattern charuco --size --spacing)")
    _board_options(p, required=False)
    p.add_argument("--hold-out", metavar="ID,ID", help="marker ids left out of the fit to measure the floor "
                   "error (default: leave each marker out in turn)")
    p.add_argument("-o", "--output", required=True, metavar="CAM.yaml", help="calibration file to write (may be the input)")
    p.add_argument("--force", action="store_true", help="replace an existing output file other than the input")
    _json_and_handler(p, run_extrinsics)

    p = sub.add_parser("stereo", help="the pose of camera 1 relative to camera 0 from image pairs of a board",
                       description="Fit the relative pose of two calibrated cameras from pairs of images of the "
                       "same board; writes camera 1's file with its pose in camera 0's frame.")
    p.add_argument("calibration0", metavar="CAM0.yaml", help="camera 0's calibration file")
    p.add_argument("calibration1", metavar="CAM1.yaml", help="camera 1's calibration file")
    p.add_argument("--images0", nargs="+", required=True, metavar="IMAGE", help="camera 0's images (or a folder), in pair order")
    p.add_argument("--images1", nargs="+", required=True, metavar="IMAGE", help="camera 1's images (or a folder), in pair order")
    _board_options(p, required=True)
    p.add_argument("-o", "--output", metavar="CAM1.yaml", help="write camera 1 with its pose in camera 0's frame (may be CAM1.yaml)")
    p.add_argument("--force", action="store_true", help="replace an existing output file other than CAM1.yaml")
    _json_and_handler(p, run_stereo)

    p = sub.add_parser("colours", help="marker colour thresholds from declared regions of an image",
                       description="Derive each marker colour's thresholds from regions of a frame and warn "
                       "when two colours are too close for the lighting.")
    p.add_argument("image", metavar="IMAGE", help="a colour frame from the camera")
    p.add_argument("--regions", required=True, metavar="REGIONS.toml",
                   help='TOML file: [regions] red = ["circle:CX,CY,R", "box:X,Y,W,H"] (pixels)')
    p.add_argument("-o", "--output", required=True, metavar="COLOURS.toml", help="colour file to write")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--min-margin", type=float, default=10.0, metavar="DEG",
                   help="warn about colour pairs whose hue margin is below DEG degrees (default 10)")
    _json_and_handler(p, run_colours)

    p = sub.add_parser("export", help="write a calibration in another program's format (ROS camera_info)",
                       description="Write a camera's intrinsics as ROS camera_info YAML, the layout "
                       "camera_calibration_parsers and camera_info_manager read (the pose is left out).")
    p.add_argument("calibration", metavar="CAM.yaml", help="the calibration file to export")
    p.add_argument("--ros", action="store_true", required=True, help="ROS camera_info YAML (the only format)")
    p.add_argument("-o", "--output", required=True, metavar="CAMERA_INFO.yaml", help="file to write")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    _json_and_handler(p, run_export)

    p = sub.add_parser("check", help="residuals and two-camera agreement of calibrations on new images",
                       description="With one calibration file: residuals on each image. With two: each "
                       "image pair (camera 0's image, then camera 1's) is also checked for how far apart "
                       "the two cameras put the same points.")
    p.add_argument("paths", nargs="+", metavar="CAM.yaml [CAM1.yaml] IMAGE",
                   help="one or two calibration files (.yaml/.yml), then images (in pairs with two files)")
    p.add_argument("--markers", metavar="SURVEY.toml", help="check on surveyed floor markers")
    _board_options(p, required=False)
    _json_and_handler(p, run_check)


def _board_options(p: argparse.ArgumentParser, *, required: bool) -> None:
    p.add_argument("--pattern", choices=BOARD_KINDS, required=required,
                   help="board kind: chessboard, circles (symmetric), acircles (asymmetric), charuco")
    p.add_argument("--size", required=required, metavar="WxH",
                   help="OpenCV pattern size: inner corners (chessboard), circles (grids), squares (charuco)")
    p.add_argument("--spacing", type=float, required=required, metavar="MM",
                   help="square side or circle spacing in millimetres (acircles: distance between rows)")
    p.add_argument("--marker", type=float, metavar="MM", help="charuco: marker side in mm (default 0.75 * spacing)")
    p.add_argument("--dictionary", default="DICT_4X4_50", help="charuco: ArUco dictionary (default DICT_4X4_50)")
    p.add_argument("--legacy", action="store_true", help="charuco: boards printed by OpenCV before 4.6 (even rows)")


def _json_and_handler(p: argparse.ArgumentParser, handler: Callable[[argparse.Namespace], int]) -> None:
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(handler=handler)
