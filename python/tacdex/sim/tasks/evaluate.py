"""Success rates of the scripted experts on a seed set, with failures by cause."""
from __future__ import annotations

import time

from . import TASKS, TaskEnv, make_task, run_episode


def evaluate(task_name: str, seeds, progress: bool = False) -> dict:
    task = make_task(task_name)
    env = TaskEnv(task, image=False, taxels=False)
    seeds = list(seeds)
    it = seeds
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(seeds, desc=f"{task_name} expert", unit="ep", leave=False)
        except ImportError:
            pass
    t0 = time.perf_counter()
    causes: dict[str, int] = {}
    failed = []
    steps = []
    for s in it:
        r = run_episode(task, s, env=env)
        causes[r.cause] = causes.get(r.cause, 0) + 1
        steps.append(r.steps)
        if not r.success:
            failed.append({"seed": s, "cause": r.cause, "final": r.final})
    env.sim.close()
    n = len(seeds)
    return {"task": task_name, "episodes": n, "success_rate": round((n - len(failed)) / max(n, 1), 3), "causes": causes,
            "failed": failed, "mean_steps": round(sum(steps) / max(n, 1), 1), "max_steps": max(steps) if steps else 0,
            "step_limit": task.step_limit, "seconds": round(time.perf_counter() - t0, 1)}


def parse_seeds(text: str) -> list[int]:
    """'100:130' (half-open range) or '1,2,5'."""
    if ":" in text:
        a, b = text.split(":")
        return list(range(int(a), int(b)))
    return [int(x) for x in text.split(",") if x.strip()]


__all__ = ["TASKS", "evaluate", "parse_seeds"]
