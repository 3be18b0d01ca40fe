"""`tacdex-log` console script: runs the Rust CLI (tacdex_log::cli) in this process.

The same Rust code as the `tacdex-log` binary built by cargo; here it is reached through
the extension module so that `pip install .` puts it on PATH without shipping a binary.

`tacdex-log record ... --view [OUT.rrd]` is the one option handled here, not in Rust: the
recording runs unchanged while a child process follows its file into the rerun viewer
(`tacdex.view.live`), reading only what the recorder has written.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def split_view_option(args: list[str]) -> tuple[list[str], str | None]:
    """`args` without `--view [OUT.rrd]` (or `--view=OUT.rrd`), and its value: None when
    absent, "" for a bare --view."""
    rest, view, i = [], None, 0
    while i < len(args):
        a = args[i]
        if a == "--view":
            nxt = args[i + 1] if i + 1 < len(args) else ""
            view = nxt if nxt.endswith(".rrd") else ""
            i += 2 if view else 1
            continue
        if a.startswith("--view="):
            view = a[len("--view="):]
        else:
            rest.append(a)
        i += 1
    return rest, view


def _record_spec(args: list[str]):
    """What `record` writes, read from its own arguments (clap checks them again)."""
    from .view.live import FollowSpec

    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--out")
    p.add_argument("--hand")
    p.add_argument("--split-mb")
    p.add_argument("--split-s")
    known, _ = p.parse_known_args(args)
    if not known.out or not known.hand or {"-h", "--help"} & set(args):  # clap prints the help: nothing to follow
        return None, None
    kind = "split" if known.split_mb or known.split_s else "file"
    return FollowSpec(kind, known.out), known.hand


def main(argv: list[str] | None = None) -> int:
    from tacdex_core._native import log_main

    args = list(sys.argv[1:] if argv is None else argv)
    args, view = split_view_option(args) if args[:1] == ["record"] else (args, None)
    spec, hand = _record_spec(args[1:]) if view is not None else (None, None)
    sys.stdout.flush()
    if spec is None:  # no --view (or no --out / --hand: clap names what is missing; or --help)
        return int(log_main(["tacdex-log", *args]))
    from .errors import InputError
    from .view.live import follow_in_background

    try:
        follower = follow_in_background(view, spec, Path(spec.path), hand, "tacdex-log record")
    except InputError as e:
        print(f"tacdex-log: error: {e}", file=sys.stderr)
        return 2
    with follower:
        code = int(log_main(["tacdex-log", *args]))
    return code or follower.status  # a view that failed (the follower said why) fails the command too


if __name__ == "__main__":
    sys.exit(main())
