"""`tacdex export-lerobot` / `import-lerobot`: demonstrations to and from a LeRobot dataset
(`tacdex.data.lerobot`).

    tacdex export-lerobot --data demos/flip.zarr --out lerobot/flip --task "flip the object"
    tacdex export-lerobot --data data/demos/sort --out lerobot/sort    # MCAP episodes, as train reads them
    tacdex import-lerobot --data lerobot/flip --out demos/flip_back.zarr
"""
from __future__ import annotations


def add_commands(subparsers) -> None:
    e = subparsers.add_parser(
        "export-lerobot",
        help="write demonstrations as a LeRobot dataset (v3.0, or v2.1)",
        description="Write the demonstrations `tacdex train --data` reads as a LeRobot dataset. v3.0 (default, "
        "lerobot >= 0.4): episodes together in data/chunk-000/file-000.parquet, camera frames as MP4 under videos/, "
        "meta/ (info, stats, tasks, episodes). v2.1 (lerobot 0.3): one parquet file per episode with PNG images. "
        "The simulator's privileged state is left out unless --include-privileged.",
    )
    e.add_argument("--data", required=True, help="replay buffer (zarr directory) or a directory of MCAP episodes, "
                                                 "as for `tacdex train`")
    e.add_argument("--out", required=True, metavar="DIR", help="dataset directory to create")
    e.add_argument("--fps", type=int, default=10, help="control rate of the demonstrations (timestamps = frame / fps)")
    e.add_argument("--task", default=None, metavar="TEXT", help="task description of every episode (default: the buffer's name)")
    e.add_argument("--robot-type", default=None, metavar="NAME", help="robot_type recorded in meta/info.json")
    e.add_argument("--overwrite", action="store_true", help="replace an existing dataset at OUT")
    e.add_argument("--format", default="v3.0", choices=["v3.0", "v2.1"], help="LeRobot codebase version (default v3.0)")
    e.add_argument("--no-videos", action="store_true", help="v3.0: store the camera frames in the parquet as PNG, not as MP4")
    e.add_argument("--include-privileged", action="store_true",
                   help="also export the simulator's privileged state (observation.privileged: object pose, on sort "
                        "the heavy flag), which a policy on the robot does not have; left out by default")
    e.set_defaults(func=run_export_lerobot)

    i = subparsers.add_parser(
        "import-lerobot",
        help="read a LeRobot (v3.0) dataset into a replay buffer for `tacdex train`",
        description="Read a LeRobot v3.0 dataset with the fields tacdex exports (observation.image, observation.state, "
        "observation.tactile.raw_force, action) into a zarr replay buffer that `tacdex train --data` reads.",
    )
    i.add_argument("--data", required=True, metavar="DIR", help="LeRobot dataset directory (with meta/info.json)")
    i.add_argument("--out", required=True, metavar="ZARR", help="replay buffer to create")
    i.add_argument("--overwrite", action="store_true", help="replace an existing replay buffer at OUT")
    i.set_defaults(func=run_import_lerobot)


def run_export_lerobot(args) -> int:
    from .lerobot.export import export_lerobot

    summary = export_lerobot(args.data, args.out, fps=args.fps, task=args.task, robot_type=args.robot_type,
                             overwrite=args.overwrite, format=args.format, videos=False if args.no_videos else None,
                             include_privileged=args.include_privileged)
    print(f"exported {summary.episodes} episodes ({summary.frames} frames, task {summary.task!r}) "
          f"to {summary.out} as a LeRobot {summary.format} dataset ({summary.videos} video files)")
    if summary.privileged_left_out:
        print("left out the simulator's privileged state (--include-privileged adds it as observation.privileged)")
    return 0


def run_import_lerobot(args) -> int:
    from .lerobot.importer import import_lerobot

    # its errors name the path and the problem (not a dataset, an older version, missing fields)
    _, summary = import_lerobot(args.data, args.out, overwrite=args.overwrite)
    print(f"imported {summary.episodes} episodes ({summary.frames} frames; keys {', '.join(summary.keys)}) "
          f"into {summary.out}; train on it with `tacdex train --data {summary.out} ...`")
    return 0
