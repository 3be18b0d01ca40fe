"""docs/tasks_ridge_hidden.png: what the ridge task hides and what the thumb feels.

Top: the ridge's face close up, for each direction (the policies' camera never sees this
face). Middle: the thumb tip pad's normal counts in the hold, one episode per direction. Bottom:
over expert episodes, the pattern measure the expert decides by (`line_ratio`) against the
vertical load the pads carry: the pattern splits the classes, the load does not.

    python -m tacdex.sim.tasks.ridge_figure docs/tasks_ridge_hidden.png --seeds 0:100
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tacdex.runstate import save_figure
from .base import TaskEnv, run_episode
from .ridge import CLOSEUP_CAMERA, DIRECTIONS, Ridge
from .sort import touch_counts, vertical_load


def hold_readings(seeds) -> list[dict]:
    """Per expert episode: the direction, the thumb pad's mean counts and the mean vertical load
    over the hold, the expert's line ratio and the outcome."""
    task = Ridge()
    env = TaskEnv(task, image=False, taxels=False)
    decide, rows, held = task.decide, [], {}

    def spy(sim, readings):
        held["counts"] = np.mean([c for c, _ in readings], axis=0)
        return decide(sim, readings)

    read = task.read_touch

    def read_and_weigh(sim):
        held.setdefault("loads", []).append(vertical_load(sim, touch_counts(sim)))
        return read(sim)

    task.decide, task.read_touch = spy, read_and_weigh
    for s in seeds:
        held.clear()
        r = run_episode(task, s, env=env)
        rows.append({"seed": s, "ridge": r.init["ridge"], "mass": r.init["mass"], "counts": held["counts"],
                     "load_n": float(np.mean(held["loads"])), "line_ratio": task.decision["line_ratio"], "success": r.success})
    env.sim.close()
    return rows


def closeups(width: int = 240, height: int = 200) -> list[np.ndarray]:
    task = Ridge()
    env = TaskEnv(task, image=False, taxels=False)
    out = []
    for d in DIRECTIONS:
        task.sample = lambda rng, d=d: dict(Ridge().sample(rng), ridge=d)
        env.reset(0)
        out.append(env.sim.render(camera=CLOSEUP_CAMERA, width=width, height=height))
    env.sim.close()
    return out


def save(path: str | Path, seeds) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = hold_readings(seeds)
    fig, ax = plt.subplots(3, 2, figsize=(7.5, 9.5), gridspec_kw={"height_ratios": [1.0, 0.8, 1.1]})
    for a, im, d in zip(ax[0], closeups(), DIRECTIONS):
        a.imshow(im)
        a.set_title(f"{d} ridge -> {'+y (blue)' if d == 'horizontal' else '-y (yellow)'} zone", fontsize=9)
        a.axis("off")
    for a, d in zip(ax[1], DIRECTIONS):
        one = next(r for r in rows if r["ridge"] == d and r["success"])
        # the pad's 3 columns (world y) of 5 taxels, top to bottom; the fifth curls off the face
        grid = one["counts"].reshape(3, 5)[:, :4].T
        a.imshow(grid, cmap="magma", vmin=0)
        for (i, j), v in np.ndenumerate(grid):
            a.text(j, i, f"{v:.0f}", ha="center", va="center", color="w" if v < grid.max() / 2 else "k", fontsize=8)
        a.set_title(f"thumb tip pad in the hold, seed {one['seed']} ({d})", fontsize=9)
        a.set_xticks([]), a.set_yticks([])
    gs = ax[2, 0].get_gridspec()
    ax[2, 0].remove(), ax[2, 1].remove()
    b = fig.add_subplot(gs[2, :])
    for d, c in zip(DIRECTIONS, ("tab:blue", "tab:orange")):
        pts = [(r["load_n"], r["line_ratio"]) for r in rows if r["ridge"] == d and r["line_ratio"] is not None]
        b.scatter(*np.array(pts).T, s=12, color=c, label=d)
    b.axhline(Ridge.threshold, color="k", lw=0.8, ls="--")
    ok = np.mean([r["success"] for r in rows])
    b.set_xlabel("vertical load on the pads in the hold (N): the mass, a distractor")
    b.set_ylabel("line ratio log(vertical / horizontal spread)")
    b.set_title(f"expert on seeds {rows[0]['seed']}-{rows[-1]['seed']}: {ok:.0%} success; the dashed line is its threshold", fontsize=9)
    b.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    save_figure(fig, path, dpi=80)
    plt.close(fig)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", nargs="?", default="docs/tasks_ridge_hidden.png")
    p.add_argument("--seeds", default="0:100", help="expert seeds A:B (half-open)")
    a = p.parse_args()
    lo, hi = (int(x) for x in a.seeds.split(":"))
    print(save(a.out, range(lo, hi)))


if __name__ == "__main__":
    main()
