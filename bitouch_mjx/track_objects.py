"""Set up and check the overhead ArUco tracker (deploy.aruco) before a run: print its markers, then watch.

    python -m bitouch_mjx.track_objects --tracker tracker.json --print-markers markers/   # PNGs to print
    python -m bitouch_mjx.track_objects --tracker tracker.json --frames 50                # locate, then watch

Watching locates the camera from the table markers (the fit's RMS error and the camera's position), then
prints each object's pose (task frame) once a frame, so the poses can be checked with a ruler before
`run_robot --tracker tracker.json` trusts them.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bitouch_mjx.ppo import cli

PROG = "python -m bitouch_mjx.track_objects"
MARKER_PX = 600  # a marker's printed image: 600 px across, its white margin a quarter of that on each side


def build_parser() -> cli.OneLineParser:
    p = cli.OneLineParser(prog=PROG, description="Print the tracker's markers, or locate its camera and watch.")
    p.add_argument("--tracker", required=True, type=Path, help="the tracker's config (.json, see deploy.aruco)")
    p.add_argument("--print-markers", type=Path, default=None, metavar="DIR",
                   help="write each marker as a PNG to print (at the size its file name says) and stop")
    p.add_argument("--frames", type=cli.positive_int, default=20, help="frames to watch (default 20)")
    return p


def write_markers(config, folder: Path) -> list[Path]:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, config.dictionary))
    sizes = {**{int(i): config.table_marker_size_m for i in config.table_markers},
             **{m.id: m.size_m for m in config.objects}}
    written = []
    for marker_id, size in sorted(sizes.items()):
        image = cv2.aruco.generateImageMarker(dictionary, marker_id, MARKER_PX, borderBits=1)
        margin = MARKER_PX // 4  # the quiet zone the detector needs around the black square
        image = cv2.copyMakeBorder(image, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
        path = folder / f"marker{marker_id}_{1e3 * size:g}mm.png"  # the black square's side when printed
        if not cv2.imwrite(str(path), image):
            raise OSError(f"cannot write {path}")
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from bitouch_mjx.deploy import aruco

    try:
        config = aruco.TrackerConfig.load(args.tracker)
        if args.print_markers is not None:
            for path in write_markers(config, args.print_markers):
                print(path)
            return 0
        tracker = aruco.ObjectTracker.open(config, require_objects=False)  # the table first, objects later
    except (ValueError, OSError, RuntimeError) as e:  # a bad config, no camera, a table marker unseen, a poor fit
        return cli.fail(PROG, str(e))
    try:
        position = 1e3 * tracker.task_from_camera[:3, 3]
        print(f"camera located from {len(config.table_markers)} table marker(s): "
              f"{tracker.calibration_rms_px:.2f} px RMS; "
              f"at ({position[0]:.0f}, {position[1]:.0f}, {position[2]:.0f}) mm in the task frame")
        for frame in range(args.frames):
            try:
                poses = tracker()
            except RuntimeError as e:  # a marker not (yet) in view: say so and keep watching
                print(f"frame {frame}: {e}")
                continue
            print(f"frame {frame}: " + "; ".join(
                f"object {m.id} ({1e3 * x:.1f}, {1e3 * y:.1f}, {1e3 * z:.1f}) mm, {np.rad2deg(yaw):.1f}°"
                + (f" (unseen for {missed}, last pose held)" if missed else "")
                for m, (x, y, z, yaw), missed in zip(config.objects, poses, tracker.missed)))
    except KeyboardInterrupt:
        return 130
    finally:
        tracker.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
