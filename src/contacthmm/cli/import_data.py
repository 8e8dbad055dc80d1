"""``contacthmm import FORMAT SOURCE --map MAP.toml --out DATA.csv|DATA.npz``: a lab's recording
(LeRobot dataset, robomimic HDF5 file, ROS bags) as trajectories."""

from __future__ import annotations

import argparse

FORMATS = ("lerobot", "robomimic", "rosbag")


def add_parser(subparsers, name: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        name,
        help="import a LeRobot dataset, a robomimic HDF5 file or ROS bags as trajectories (CSV or .npz)",
        description=(
            "Read a recording with an import map (MAP.toml: which fields become state:, command:, action: "
            "and meta: columns, where the mass comes from) and write the trajectories in the CSV format "
            "or as .npz. lerobot: the dataset's root folder (v2.1 or v3.0 layout); robomimic: the .hdf5 "
            "file; rosbag: one or more bags, one per episode unless the map splits them. "
            "Needs the io extra: pip install 'contacthmm[io]' (from a clone: pip install '.[io]'). "
            "See docs/importing.md."
        ),
    )
    p.add_argument("format", metavar="FORMAT", choices=FORMATS, help=f"one of {', '.join(FORMATS)}")
    p.add_argument("source", metavar="SOURCE", nargs="+", help="the dataset folder, file, or bags")
    p.add_argument("--map", required=True, metavar="MAP.toml", help="the import map")
    p.add_argument("--msg-path", metavar="DIR", default=None,
                   help="rosbag: a folder of .msg/.idl definitions (<package>/msg/<Name>.msg) of custom message "
                        "types, for bags that store none (ROS 2 sqlite3 bags)")
    p.add_argument("--out", required=True, metavar="DATA.csv|DATA.npz",
                   help="file to write; .csv (the trajectory CSV format) or .npz (lossless)")
    p.add_argument("--episodes", default=None, metavar="TABLE.csv",
                   help="per-episode values to join: a CSV with a key column 'episode' (trajectory id) or 'source' "
                        "(the file an episode came from), an optional 'mass' column (kg) and label columns "
                        "('split', 'meta:material', ...) that become meta: columns; every episode needs one row")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (it is shown on stderr, when that is a terminal, for imports that take "
                        "more than a second)")
    return p


def run(args) -> int:
    import sys
    from pathlib import Path

    from contacthmm.cli._common import CLIError, prepare_output

    if Path(args.out).suffix.lower() not in (".csv", ".npz"):
        raise CLIError(f"--out {args.out}: the output must end in .csv (trajectory CSV) or .npz")
    out = prepare_output(args.out, inputs=list(args.source) + [args.map] + ([args.episodes] if args.episodes else []))
    if args.format != "rosbag" and len(args.source) != 1:
        raise CLIError(f"{args.format} takes one SOURCE, got {len(args.source)}; only rosbag reads several bags")
    if args.format != "rosbag" and args.msg_path is not None:
        raise CLIError(f"--msg-path is for rosbag sources, not {args.format}")
    from contacthmm.io import load_map, read_lerobot, read_robomimic, read_rosbag

    mapping = load_map(args.map)
    progress = not args.quiet and sys.stderr.isatty()
    if args.format == "lerobot":
        data = read_lerobot(args.source[0], mapping, progress=progress)
    elif args.format == "robomimic":
        data = read_robomimic(args.source[0], mapping, progress=progress)
    else:
        data = read_rosbag(args.source, mapping, msg_path=args.msg_path,
                           log=None if args.quiet else print, progress=progress)
    if args.episodes:
        from contacthmm.io.episodes import episode_sources, join_episodes

        data = join_episodes(data, args.episodes, source_of=episode_sources(args.format, args.source, data))
    if out.suffix.lower() == ".npz":
        from contacthmm.data.npz_format import save_npz

        save_npz(data, out)
    else:
        from contacthmm.data.csv_format import write_csv

        write_csv(data, out)
    steps = sum(t.n_steps for t in data)
    print(f"wrote {len(data)} trajectories ({steps} steps; states {', '.join(data.state_names)}; "
          f"actions {', '.join(data.action_names)}) to {out}")
    return 0
