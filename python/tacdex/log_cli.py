"""`tacdex-log` console script: runs the Rust CLI (paxini_driver::cli) in this process.

The same Rust code as the `tacdex-log` binary built by cargo; here it is reached through
the extension module so that `pip install .` puts it on PATH without shipping a binary.
"""
from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from tacdex_core._native import log_main

    args = list(sys.argv[1:] if argv is None else argv)
    sys.stdout.flush()
    code = int(log_main(["tacdex-log", *args]))
    return code


if __name__ == "__main__":
    sys.exit(main())
