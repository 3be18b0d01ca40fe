"""Driver benchmarks; prints measured figures and ratios.

  python benches/driver.py                 # decoder, latency, record 2x1 kHz for 20 s, CPU at 30 Hz
  python benches/driver.py --record-s 600  # the 10-minute 2 ports x 1 kHz run

1. Decoder throughput through the Python API (push of 4 KiB chunks; includes making the
   numpy dict per block) vs the wire rate at 460800 baud (46,080 B/s at 8N1). The pure-Rust
   figure is `cargo bench -p paxini_protocol --bench decode`.
2. Latency: emulator writes a frame (its CLOCK_MONOTONIC after write() returned, from
   --timing) -> the frame's last block reaches Python via tacdex_core.PortReader.read().
3. `tacdex-log record` on 2 emulated ports at 1 kHz: frames lost (must be 0), then CPU use
   of the record process at the real rate (30 Hz per port).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import tacdex_core

ROOT = Path(__file__).resolve().parents[1]
HAND = ROOT / "python/tacdex/assets/hands/leap_paxini.toml"
WIRE_BPS = 460800 / 10


def tacdex_log():
    exe = Path(sys.executable).with_name("tacdex-log")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "tacdex.log_cli"]


def make_stream(frames: int) -> bytes:
    rng = np.random.default_rng(0)
    out = bytearray()
    for f in range(frames):
        for tag, grp in [(0xAA, 0xEE), (0xCC, 0xEE), (0xAA, 0xFF), (0xCC, 0xFF)]:
            b = bytearray(50)
            b[0], b[1], b[2] = tag, grp, 1
            vals = rng.integers(0, 0x7F, 45, dtype=np.uint8)
            b[3:48] = bytes(vals)
            b[48], b[49] = f & 0x7F, 0
            out += b
    return bytes(out)


def bench_decoder():
    data = make_stream(20000)  # 4 MB
    best = None
    for _ in range(3):
        d = tacdex_core.Gen2Decoder()
        t0 = time.perf_counter()
        n = 0
        for i in range(0, len(data), 4096):
            n += len(d.push(data[i:i + 4096]))
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    assert n == 80000
    mbs = len(data) / best / 1e6
    print(f"decoder (Python API, dicts+numpy per block): {mbs:.1f} MB/s, {n / best:,.0f} blocks/s, "
          f"{len(data) / best / WIRE_BPS:,.0f}x the 460800-baud wire rate")


def emulate(link, frames, rate, extra=()):
    return subprocess.Popen([*tacdex_log(), "emulate", "--link", str(link), "--rate", str(rate),
                             "--frames", str(frames), *extra], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def wait_link(link):
    t0 = time.time()
    while not Path(link).exists():
        if time.time() - t0 > 20:
            raise TimeoutError(link)
        time.sleep(0.01)


def bench_latency(tmp: Path, frames=2000, rate=200):
    link, timing = tmp / "lat", tmp / "lat.txt"
    em = emulate(link, frames, rate, ["--timing", str(timing)])
    wait_link(link)
    arr = {}
    with tacdex_core.PortReader(str(link)) as pr:
        t0 = time.time()
        while len(arr) < frames and time.time() - t0 < frames / rate + 20:
            for b in pr.read(0.2):
                if b.seq % 4 == 3:
                    arr[b.seq // 4] = time.monotonic_ns()
    em.communicate(timeout=30)
    sent = dict(tuple(map(int, ln.split())) for ln in timing.read_text().splitlines())
    lat = np.array([arr[f] - sent[f] for f in arr if f in sent]) / 1e6
    print(f"latency emulator write -> Python consumer ({len(lat)} frames at {rate} Hz): "
          f"p50 {np.percentile(lat, 50):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, max {lat.max():.3f} ms "
          f"(target p99 <= 2 ms: {'met' if np.percentile(lat, 99) <= 2 else 'NOT met'})")


def record_run(tmp: Path, rate: float, seconds: float, tag: str):
    frames = int(rate * seconds)
    links = [tmp / f"{tag}0", tmp / f"{tag}1"]
    ems = [emulate(lk, frames, rate, ["--seed", str(i)]) for i, lk in enumerate(links)]
    for lk in links:
        wait_link(lk)
    out = tmp / f"{tag}.mcap"
    cmd = [*tacdex_log(), "record", "--hand", str(HAND), "--port", str(links[0]), "--port", str(links[1]),
           "--out", str(out), "--duration", str(seconds + 3)]
    rec = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    t0 = time.time()
    sent = sum(json.loads(e.communicate()[0])["blocks_sent"] for e in ems)
    stdout = rec.stdout.read()
    _, status, ru = os.wait4(rec.pid, 0)
    wall = time.time() - t0
    s = json.loads(stdout)
    cpu = ru.ru_utime + ru.ru_stime
    return s, sent, cpu, wall, out


def bench_record(tmp: Path, seconds: float):
    s, sent, cpu, wall, out = record_run(tmp, 1000, seconds, "fast")
    lost = sent - s["blocks_recorded"]
    size = out.stat().st_size
    print(f"record 2 ports x 1 kHz for {seconds:.0f} s: {s['blocks_recorded']:,} blocks of {sent:,} sent, "
          f"lost {lost}, errors {s['errors']}, file {size / 1e6:.1f} MB "
          f"({size / s['blocks_recorded']:.0f} B/block), CPU {100 * cpu / wall:.1f}% of one core")
    s, sent, cpu, wall, _ = record_run(tmp, 30, 20, "real")
    print(f"record 2 ports x 30 Hz (real rate) for 20 s: lost {sent - s['blocks_recorded']}, "
          f"CPU {100 * cpu / wall:.2f}% of one core (target <= 5%)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--record-s", type=float, default=20.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        bench_decoder()
        bench_latency(tmp)
        bench_record(tmp, a.record_s)


if __name__ == "__main__":
    main()
