"""Peak memory of `tacdex-log info` and `tacdex-log recover` on one large synthetic log, for
one or more builds of tacdex-log side by side (e.g. before and after a change to how logs
are read):

    python benches/log_memory.py --mb 200 --binary before=/tmp/tacdex-log-old \\
        --binary after=target/release/tacdex-log

The log is written once with tacdex_core.Recorder: camera images of random noise (they do not
compress, so the file has the size asked for), the LEAP hand's tactile counts at 100 Hz and
its joints. Each run is its own child process; its peak resident set size is the child's
ru_maxrss (os.wait4), which counts file pages mapped and touched as well as heap.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import tacdex_core

HAND = Path(__file__).resolve().parents[1] / "python/tacdex/assets/hands/leap_paxini.toml"
IMAGE_SHAPE = (480, 640, 3)
IMAGE_HZ, TACTILE_HZ = 30, 100


def write_log(path: Path, megabytes: float, seed: int = 0) -> None:
    hand = tacdex_core.Hand.from_description(HAND)
    rng = np.random.default_rng(seed)
    images = int(np.ceil(megabytes * 1e6 / np.prod(IMAGE_SHAPE)))
    t0 = time.time_ns()
    with tacdex_core.Recorder(path, sensor_names=hand.sensor_names, sensor_taxels=hand.taxels_per_sensor) as rec:
        for i in range(images):
            t = t0 + i * 10**9 // IMAGE_HZ
            rec.write_image("wrist", rng.integers(0, 256, IMAGE_SHAPE, dtype=np.uint8), t_ns=t)
            for k in range(TACTILE_HZ // IMAGE_HZ):
                tk = t + k * 10**9 // TACTILE_HZ
                rec.write_tactile(None, rng.integers(0, 2000, (hand.num_taxels, 3), dtype=np.int16), t_ns=tk)
                rec.write_joints(hand.joint_names, rng.uniform(-1, 1, hand.num_joints).tolist(), t_ns=tk)


def peak_rss_mb(argv: list[str]) -> tuple[float, float]:
    """(peak resident set size in MiB, wall seconds) of one run of `argv`."""
    start = time.perf_counter()
    child = subprocess.Popen(argv, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise SystemExit(f"{argv} failed with exit code {child.returncode}")
    return usage.ru_maxrss / 1024, time.perf_counter() - start  # ru_maxrss is in KiB on Linux


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mb", type=float, default=200, help="size of the synthetic log, MB")
    p.add_argument("--binary", action="append", required=True, metavar="NAME=PATH", help="a tacdex-log build to measure")
    p.add_argument("--log", type=Path, help="measure this log instead of writing one")
    args = p.parse_args()
    builds = dict(b.split("=", 1) for b in args.binary)
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log or Path(tmp) / "big.mcap"
        if args.log is None:
            write_log(log, args.mb)
        size_mb = log.stat().st_size / 2**20
        print(f"log: {log} ({size_mb:.1f} MiB); this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB peak")
        print(f"{'build':<10} {'command':<8} {'peak RSS MiB':>12} {'x log size':>11} {'wall s':>7}")
        results = {}
        for name, binary in builds.items():
            for command in ("info", "recover"):
                argv = [binary, "info", str(log)] if command == "info" else [binary, "recover", str(log), str(Path(tmp) / "out.mcap")]
                rss, wall = peak_rss_mb(argv)
                results[name, command] = rss
                print(f"{name:<10} {command:<8} {rss:12.1f} {rss / size_mb:11.2f} {wall:7.1f}")
        if len(builds) == 2:
            a, b = builds
            for command in ("info", "recover"):
                print(f"{command}: {b} / {a} peak RSS = {results[b, command] / results[a, command]:.2f}")


if __name__ == "__main__":
    main()
