"""Simulator throughput (issue 4), measured here and printed:
physics steps/s with the taxel model on and off, rendered frames/s at the default camera
size, play-data frames/s (simulation + taxels + MCAP writing).

    MUJOCO_GL=egl .venv/bin/python benches/sim.py [--steps 2000] [--frames 200] [--episodes 2]
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from tacdex.sim import HandSim
from tacdex.sim.probe import press
from tacdex.sim.play import PlayConfig, generate


def _busy_sim(taxels: bool) -> HandSim:
    """A sphere pressing the index pulp with 3 N and one on the table, so there are pad contacts."""
    sim = press("index_pulp", 3.0).sim
    sim.taxels_enabled = taxels
    return sim


def bench_steps(n: int, taxels: bool) -> tuple[float, int]:
    sim = _busy_sim(taxels)
    touching = int((sim.tactile(noise=False)[:, 2] > 0).sum())
    t0 = time.perf_counter()
    for _ in range(n):
        sim.step()
        if taxels:
            sim.tactile()
    dt = time.perf_counter() - t0
    sim.close()
    return n / dt, touching


def bench_render(n: int) -> tuple[float, str]:
    sim = _busy_sim(False)
    sim.render()
    t0 = time.perf_counter()
    for _ in range(n):
        sim.render()
    dt = time.perf_counter() - t0
    size = f"{sim.config.width}x{sim.config.height}"
    sim.close()
    return n / dt, size


def bench_play(episodes: int, steps: int, camera: bool) -> float:
    frames = 0
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        generate(d, episodes, seed=0, cfg=PlayConfig(steps=steps, camera=camera), progress=False)
        dt = time.perf_counter() - t0
        frames = episodes * steps
    return frames / dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--episode-steps", type=int, default=200)
    a = ap.parse_args()
    off, _ = bench_steps(a.steps, False)
    on, touching = bench_steps(a.steps, True)
    fps, size = bench_render(a.frames)
    play = bench_play(a.episodes, a.episode_steps, False)
    play_cam = bench_play(1, a.episode_steps // 2, True)
    dt = HandSim().config.timestep
    print(f"physics steps/s, taxels off            : {off:9.0f}  ({off * dt:.1f}x real time, dt={dt * 1e3:.0f} ms)")
    print(f"physics steps/s, taxels on (every step): {on:9.0f}  ({on / off:.2f}x of off; {touching} taxels in contact)")
    print(f"rendered frames/s, {size} diagonal camera: {fps:9.1f}  (MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
    print(f"play-data frames/s (20 Hz, MCAP written) : {play:9.1f}  (no camera)")
    print(f"play-data frames/s with camera images    : {play_cam:9.1f}")


if __name__ == "__main__":
    main()
