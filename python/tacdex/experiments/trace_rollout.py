"""Roll out one trained policy on one evaluation seed and print what it saw and did, step by
step: the task's privileged state, the measured wrist position and the commanded one. The
way to see *how* a closed-loop episode fails, where the bench only says `wrong_zone`.

    python -m tacdex.experiments.trace_rollout --policy out/exp/priv/policy --task sort --seed 100000 --every 4

Also writes the whole trace as JSON (`--out`), for plotting.
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True)
    p.add_argument("--task", required=True)
    p.add_argument("--seed", type=int, default=100_000)
    p.add_argument("--steps", type=int, default=None, help="at most this many steps (default: the task's limit)")
    p.add_argument("--every", type=int, default=4, help="print every n-th step")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", help="write the trace here as JSON")
    a = p.parse_args()

    import torch

    from tacdex.bench.rollout import make_env
    from tacdex.sim.tasks import policy_obs
    from tacdex.policy.policy import Policy

    torch.set_num_threads(a.threads)
    policy = Policy.load(a.policy)
    env = make_env(a.task, None, a.steps)
    env.image = policy.use_image
    obs = env.reset(a.seed)
    policy.reset(a.seed)
    names = env.task.privileged_names
    rows = []
    try:
        for t in range(env.task.step_limit):
            po = policy_obs(obs, env)
            act = np.asarray(policy.act(po), float)
            rows.append({"t": t, "privileged": po["privileged"].tolist(), "wrist": po["arm_pose"][:3].tolist(), "command": act[:3].tolist()})
            if t % a.every == 0:
                priv = " ".join(f"{n}={v:+.3f}" for n, v in zip(names, po["privileged"]))
                print(f"{t:4d}  {priv}  wrist {np.round(po['arm_pose'][:3], 3)}  command {np.round(act[:3], 3)}", flush=True)
            obs, done = env.step(act)
            if done:
                break
        result = "success" if env.success() else env.task.failure(env.sim, env.init)
    finally:
        env.sim.close()
    print(f"seed {a.seed}: {result} after {env.t} steps; ranges {policy.range_report()}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"policy": a.policy, "task": a.task, "seed": a.seed, "result": result, "steps": rows}, f)


if __name__ == "__main__":
    main()
