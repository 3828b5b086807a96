"""The command line:

    tandem-detector --camera top --serial 123456789012 --config workcell.toml
    tandem-detector --camera top --replay DIR --config workcell.toml
    tandem-detector calibrate --camera top --serial ... --config workcell.toml \\
        --board 7x5 --square-m 0.06 --marker-m 0.045 \\
        --board-position 0.4,-0.2,0.0 --board-rpy-deg 180,0,0

Errors are one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from . import DetectorError
from .pose import DEFAULT_MIN_VISIBILITY

log = logging.getLogger("tandem_detector")


def numbers(text: str, count: int, flag: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise DetectorError(f"{flag} {text!r}: expected {count} comma-separated numbers") from None
    if len(values) != count:
        raise DetectorError(f"{flag} {text!r}: expected {count} comma-separated numbers, got {len(values)}")
    return values


def source_arguments(parser: argparse.ArgumentParser):
    parser.add_argument("--camera", required=True, help="the camera's name in the workcell file (top, side)")
    parser.add_argument("--config", required=True, type=Path, help="Tandem's workcell file (TOML)")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--serial", help="the RealSense camera's serial number")
    where.add_argument("--replay", type=Path, metavar="DIR", help="frames from a directory (see `--record`)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--loop", action="store_true", help="replay the directory over and over")
    parser.add_argument("--every-frame", action="store_true", help="with --replay: process every frame, however slowly")


def open_source(args):
    from .frames import RealSenseSource, ReplaySource

    if args.replay is not None:
        return ReplaySource(args.replay, loop=args.loop, every_frame=args.every_frame)
    return RealSenseSource(args.serial, args.width, args.height, args.fps)


def run_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tandem-detector",
        description="Publish a person's wrist seen by a RealSense camera as geometry_msgs/PointStamped "
        "in the robot's base frame on /camera_NAME/wrist. `tandem-detector calibrate --help` finds a camera's pose.",
    )
    source_arguments(parser)
    parser.add_argument("--hand", choices=["right", "left"], default="right", help="the person's hand to track")
    parser.add_argument(
        "--min-visibility",
        type=float,
        default=DEFAULT_MIN_VISIBILITY,
        help="MediaPipe landmark visibility below which nothing is published",
    )
    parser.add_argument("--record", type=Path, metavar="DIR", help="also save every frame into DIR, for --replay")
    parser.add_argument(
        "--trace", type=Path, metavar="FILE", help="write each published point as a JSON line: pixel, depth, camera and base points"
    )
    return parser


def calibrate_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tandem-detector calibrate",
        description="Find a camera's pose from a ChArUco board at a known pose in the robot's base frame, "
        "and write it into the workcell file (position, orientation, and a look_at on the new axis).",
    )
    source_arguments(parser)
    parser.add_argument("--board", default="7x5", help="squares across x and y, e.g. 7x5")
    parser.add_argument("--square-m", type=float, default=0.06, help="a square's side (m)")
    parser.add_argument("--marker-m", type=float, default=0.045, help="a marker's side (m)")
    parser.add_argument("--dictionary", default="DICT_5X5_100", help="the ArUco dictionary (OpenCV's name)")
    parser.add_argument("--board-position", required=True, help="x,y,z (m) of the board's origin in the base frame")
    parser.add_argument("--board-rpy-deg", default="180,0,0", help="roll,pitch,yaw (deg) of the board in the base frame")
    parser.add_argument("--frames", type=int, default=30, help="frames showing the board to average")
    parser.add_argument("--dry-run", action="store_true", help="print the pose, do not write the file")
    return parser


def run(argv: list[str]) -> None:
    args = run_parser().parse_args(argv)
    from .workcell import load_camera

    camera = load_camera(args.config, args.camera)
    source = open_source(args)
    from .detector import Trace, run as run_loop
    from .frames import Recorder
    from .pose import WristFinder
    from .publish import WristPublisher, topic

    finder = WristFinder(args.hand, args.min_visibility, stream=True)
    publisher = WristPublisher(args.camera)
    recorder = Recorder(args.record, source.intrinsics) if args.record else None
    trace = Trace(args.trace) if args.trace else None
    log.info(f"camera {args.camera}: publishing the {args.hand} wrist on {topic(args.camera)} in frame base")
    try:
        run_loop(source, finder, camera, publisher if trace is None else trace.wrap(publisher), recorder)
    finally:
        for thing in (trace, recorder, source, finder, publisher):
            if thing is not None:
                thing.close()


def calibrate(argv: list[str]) -> None:
    args = calibrate_parser().parse_args(argv)
    import numpy as np

    from .calibrate import Board, calibrate as solve, rpy_rotation
    from .workcell import Pose, load_camera, rotation_to_quaternion, write_camera_pose

    load_camera(args.config, args.camera)  # the camera exists, the file is sound
    try:
        squares_x, squares_y = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise DetectorError(f"--board {args.board!r}: expected squares across x and y, e.g. 7x5") from None
    board = Board(squares_x, squares_y, args.square_m, args.marker_m, args.dictionary)
    board_in_base = Pose(
        rpy_rotation(*numbers(args.board_rpy_deg, 3, "--board-rpy-deg")),
        np.array(numbers(args.board_position, 3, "--board-position")),
    )
    source = open_source(args)
    try:
        pose, error, used = solve(source, source.intrinsics, board, board_in_base, args.frames)
    finally:
        source.close()
    q = rotation_to_quaternion(pose.rotation)
    summary = (
        f"camera {args.camera} in the base frame: position [{', '.join(f'{v:.4f}' for v in pose.translation)}], "
        f"orientation [{', '.join(f'{v:.6f}' for v in q)}] (x, y, z, w), from {used} frames, "
        f"reprojection error {error:.2f} px"
    )
    print(summary)
    if not args.dry_run:
        write_camera_pose(args.config, args.camera, pose)
        print(f"written to {args.config}")


def stop(*_):
    """SIGTERM ends the loop as Ctrl-C does, so the camera is released."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s", stream=sys.stderr)
    signal.signal(signal.SIGTERM, stop)
    try:
        if argv[:1] == ["calibrate"]:
            calibrate(argv[1:])
        else:
            run(argv)
    except DetectorError as e:
        print(f"tandem-detector: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
