"""``rh5opt export FORMAT RESULT_DIR``: a result folder written in a robot-side format.

One format so far, ``ros2``: a ROS 2 bag of the plan (and of the folder's simulations),
written without ROS by :func:`rh5opt.export.ros2.export_ros2`. Nothing heavy is imported
until the command runs (``rosbags`` is an optional dependency: ``pip install 'rh5opt[ros2]'``).
"""

from __future__ import annotations

import argparse

from rh5opt.cli.registry import subcommand

#: Bag formats, the first the default: rh5opt.export.ros2.FORMATS, restated so that the
#: parser is built without importing it (tests/test_ros2_bags.py checks they agree).
BAG_FORMATS = ("mcap", "sqlite3")


def _add_ros2_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="RESULT_DIR",
                        help="a result directory of `rh5opt solve` (holding solution.npz)")
    parser.add_argument("--out", metavar="DIR", required=True,
                        help="the bag folder to write (it must not exist, unless --force)")
    parser.add_argument("--format", default=BAG_FORMATS[0], choices=BAG_FORMATS,
                        help="storage: mcap (default: rosbag2's default since Iron, Foxglove's "
                             "native format) or sqlite3 (.db3, for Humble)")
    parser.add_argument("--link-transforms", action="store_true",
                        help="add the links' transforms robot_state_publisher would publish (every "
                             "movable joint on /tf, the fixed ones on /tf_static), so that Foxglove "
                             "shows the robot moving without ROS; leave out to play the bag into a "
                             "stack that runs robot_state_publisher")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing bag at --out (atomically: the new bag is "
                             "written beside it and renamed into place)")


def _add_export_arguments(parser: argparse.ArgumentParser) -> None:
    formats = parser.add_subparsers(dest="export_format", metavar="FORMAT")
    formats.required = True
    ros2 = formats.add_parser("ros2", help="a ROS 2 bag (MCAP or SQLite3) of the plan, without ROS",
                              description="Write a ROS 2 bag of a result folder's plan: "
                                          "JointTrajectory, JointState, TF and one WrenchStamped "
                                          "per foot at 1 kHz, and /robot_description.")
    _add_ros2_arguments(ros2)
    ros2.set_defaults(_export=_run_ros2)


@subcommand("export", "write a result folder in a robot-side format (ros2: a ROS 2 bag)",
            _add_export_arguments)
def run_export(args: argparse.Namespace) -> int:
    return int(args._export(args))


def _run_ros2(args: argparse.Namespace) -> int:
    from rh5opt.export.ros2 import export_ros2

    info = export_ros2(args.directory, args.out, fmt=args.format, force=args.force,
                       link_transforms=args.link_transforms)
    total = sum(info.counts.values())
    print(f"wrote the ROS 2 bag {info.path} ({info.format}, {info.bytes / 1e6:.2f} MB): "
          f"{total} messages on {len(info.counts)} topics in {info.seconds:.2f} s, the plan from "
          f"{info.source}")
    for topic, count in info.counts.items():
        print(f"  {topic}: {count}")
    if not info.converged:
        print(f"note: the solve did NOT converge ({info.status}); the bag says so in its custom data")
    return 0
