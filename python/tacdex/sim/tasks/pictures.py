"""A strip of frames of an expert rollout per task (docs/tasks_<task>.png)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import make_task
from tacdex.runstate import save_figure
from .base import TaskEnv, run_episode


def rollout_frames(task_name: str, seed: int = 0, frames: int = 5, width: int = 320, height: int = 240) -> tuple[list[np.ndarray], list[int], bool]:
    task = make_task(task_name)
    env = TaskEnv(task, image=False, taxels=False)
    n = run_episode(task, seed, env=env).steps  # its length; the rerun below is identical (deterministic)
    picks = set(np.linspace(0, n, frames).round().astype(int).tolist())
    env.reset(seed)
    images, steps = [], []
    expert = task.expert(env)
    for k in range(n + 1):
        if k in picks:
            images.append(env.sim.render(width=width, height=height))
            steps.append(k)
        if k == n:
            break
        env.step(next(expert))
    ok = env.success()
    env.sim.close()
    return images, steps, ok


def save_strip(task_name: str, path: str | Path, seed: int = 0, frames: int = 5) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images, steps, ok = rollout_frames(task_name, seed, frames)
    fig, axes = plt.subplots(1, len(images), figsize=(3.2 * len(images), 2.8))
    for ax, im, k in zip(np.atleast_1d(axes), images, steps):
        ax.imshow(im)
        ax.set_title(f"step {k} ({k / 10:.1f} s)", fontsize=9)
        ax.axis("off")
    fig.suptitle(f"{task_name}: scripted expert, seed {seed} ({'success' if ok else 'failure'})", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    save_figure(fig, path, dpi=80)
    plt.close(fig)
    return path


if __name__ == "__main__":
    import sys

    from . import TASKS

    out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs")
    for name in TASKS:
        print(save_strip(name, out / f"tasks_{name}.png"))
