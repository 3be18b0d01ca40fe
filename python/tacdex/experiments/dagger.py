"""DAgger data: a trained policy acts, the scripted expert labels the states it visits.

Behaviour cloning only sees the expert's own states. A cloned policy drifts off them in
closed loop and, where the demonstrations never show what to do there, follows its drift
(on sort it carried the block to the side its wrist had wandered to, whatever the touch
said: results/sort-clock). These episodes are the policy's own states with the expert's
actions, written as demonstrations (same topics, `tacdex train` reads them unchanged), to
be trained on together with the original demonstrations (Ross et al. 2011, one iteration).

    python -m tacdex.experiments.dagger --policy runs/ours --task sort --seeds 2000:2100 --out data/dagger/sort
"""
from __future__ import annotations

import json
from pathlib import Path

from tacdex.runstate import atomic_write_json

from tacdex.sim.tasks import make_task
from tacdex.sim.tasks.base import TaskEnv, run_episode
from tacdex.sim.tasks.demos import write_demo


def collect(policy_path: str | Path, task_name: str, seeds: list[int], out: str | Path, threads: int = 1,
            progress: bool = True) -> list[dict]:
    """Roll out the policy at `policy_path` on `seeds` with expert labels; writes
    out/episode_XXXX.mcap for every episode whose labels the task accepts
    (`Task.labels_usable`), and out/dagger.json with a row per seed."""
    import torch

    from tacdex.sim.tasks import policy_obs
    from tacdex.policy import Policy

    torch.set_num_threads(threads)
    task = make_task(task_name)
    policy = Policy.load(str(policy_path))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = TaskEnv(task, image=True, taxels=True)
    bar = _bar(len(seeds), f"{task_name} dagger") if progress else None
    rows, kept = [], 0
    try:
        for s in seeds:
            policy.reset(s)
            res = run_episode(task, s, env=env, record=True, policy=lambda obs: policy.act(policy_obs(obs, env)),
                              expert_labels=True)
            usable = task.labels_usable()
            row = {"seed": int(s), "policy_success": res.success, "cause": res.cause, "steps": res.steps, "kept": usable,
                   "decision": getattr(task, "decision", None)}
            if usable:
                path = write_demo(out / f"episode_{kept:04d}.mcap", res, env.sim.joint_names, env.sim.sensor_names,
                                  privileged_names=task.privileged_names)
                row["file"] = path.name
                kept += 1
            rows.append(row)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(kept=f"{kept}/{len(rows)}", policy_ok=sum(r["policy_success"] for r in rows))
    finally:
        if bar is not None:
            bar.close()
        env.sim.close()
    atomic_write_json({"task": task_name, "policy": str(policy_path), "labels": "expert (DAgger)", "episodes": rows},
                      out / "dagger.json")
    return rows


def _bar(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep")


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a trained policy (its directory, or its run's)")
    p.add_argument("--task", required=True)
    p.add_argument("--seeds", required=True, help="'A:B' (half-open range) or a comma list; keep them apart from the demos' and evaluation's")
    p.add_argument("--out", required=True)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    from tacdex.sim.tasks.evaluate import parse_seeds

    rows = collect(a.policy, a.task, parse_seeds(a.seeds), a.out, threads=a.threads)
    print(json.dumps({"episodes": len(rows), "kept": sum(r["kept"] for r in rows),
                      "policy_success": sum(r["policy_success"] for r in rows)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
