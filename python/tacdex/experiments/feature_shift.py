"""How far a policy's observation features move between demonstration states and its own
rollouts, per input block (camera, tactile encoder, proprioception, net force, clock).

The range monitor (`Policy.range_report`) watches the normalised proprioception and net
force only. A policy that reads an input correctly on demonstrations and ignores it in
closed loop can be driven by a block the monitor does not see: the tactile encoder's
512 features or the camera's. This script feeds held-out demonstrations through `act`
(the same feature path as a rollout), then rolls the policy out on the evaluation seeds,
and compares the per-frame features around a window of steps.

    python -m tacdex.experiments.feature_shift --policy out/s10/ours_frz_8k --data out/exp/sort_ydart_heldout.zarr \\
        --task sort --episodes 10 --steps 30:50 --out results/sort-budget/feature_shift_ours_frz_8k.json

Only the frames the sampling calls read are encoded (two per chunk), so the window holds
those. Per block, against the per-dimension mean and std of half the demonstrations: the
mean |z| and the share of frames whose mean z^2 is above that half's 99th percentile, for
the other half (the control: unseen demonstration frames) and for the closed-loop frames.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


class FeatureTap:
    """The features `Policy` computes for the frames its sampling calls read (the two frames
    of each observation window, not every frame), with the episode step of each: a call
    encodes the newest frames, so its n rows are steps policy.step - n .. policy.step - 1."""

    def __init__(self, policy):
        self.rows: list[tuple[int, np.ndarray]] = []
        inner = policy.model.frame_features

        def tapped(*args, **kw):
            out = inner(*args, **kw)
            rows = out.detach().cpu().numpy()
            self.rows.extend(zip(range(policy.step - len(rows), policy.step), rows))
            return out

        policy.model.frame_features = tapped

    def take(self, lo: int, hi: int) -> np.ndarray:
        rows, self.rows = self.rows, []
        return np.asarray([x for step, x in rows if lo <= step < hi])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True)
    p.add_argument("--data", required=True, help="held-out demonstrations (replay buffer)")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=10, help="demonstrations and rollouts each")
    p.add_argument("--steps", default="30:50", help="A:B, the episode steps compared")
    p.add_argument("--out")
    a = p.parse_args()

    import torch

    from tacdex.bench.config import BenchConfig
    from tacdex.bench.rollout import make_env, rollout
    from tacdex.data.logs import open_data
    from tacdex.policy import Policy

    torch.set_num_threads(1)
    lo, hi = (int(x) for x in a.steps.split(":"))
    policy = Policy.load(a.policy)
    tap = FeatureTap(policy)
    buf = open_data(a.data, progress=False)
    ends = np.asarray(buf.episode_ends)
    starts = np.concatenate([[0], ends[:-1]])
    keys = {"joints": buf["joints"], "arm_pose": buf["arm_pose"], "raw_force": buf["raw_force"]}
    if policy.use_image:
        keys["image"] = buf["image"]
    t0 = time.perf_counter()
    demo = []
    for e in range(min(a.episodes, len(ends))):
        policy.reset(e)
        for t in range(starts[e], ends[e]):
            policy.act({k: np.asarray(v[t]) for k, v in keys.items()})
        demo.append(tap.take(lo, hi))
    env = make_env(a.task, None, None)
    seeds = [BenchConfig().eval_seed + i for i in range(a.episodes)]
    closed, causes = [], []
    for s in seeds:
        out = rollout(env, policy, s, hold=10)
        closed.append(tap.take(lo, hi))
        causes.append(out.cause)
    # statistics from one half of the demonstrations; the other half is the control that
    # shows what unseen demonstration frames score against them
    half = len(demo) // 2
    ref_x, ctl_x, closed_x = np.concatenate(demo[:half]), np.concatenate(demo[half:]), np.concatenate(closed)

    report = {}
    for name, sl in policy.model.obs_encoder.feature_blocks():
        r, ctl, c = (x[:, sl] for x in (ref_x, ctl_x, closed_x))
        width = r.shape[1]
        mu, sd = r.mean(0), r.std(0) + 1e-6
        q99 = np.quantile((((r - mu) / sd) ** 2).mean(1), 0.99)
        row = {"dims": width}
        for label, x in (("demo", ctl), ("closed", c)):
            z = (x - mu) / sd
            row[f"{label}_mean_abs_z"] = round(float(np.abs(z).mean()), 3)
            row[f"{label}_share_above_q99"] = round(float(((z ** 2).mean(1) > q99).mean()), 3)
        report[name] = row
        print(f"{name:16s} ({width:4d} dims): mean |z| unseen demos {row['demo_mean_abs_z']:.2f}, closed loop "
              f"{row['closed_mean_abs_z']:.2f}; frames beyond the reference's 99th percentile: unseen demos "
              f"{100 * row['demo_share_above_q99']:.0f} %, closed loop {100 * row['closed_share_above_q99']:.0f} %", flush=True)
    summary = {"policy": a.policy, "data": a.data, "task": a.task, "steps": [lo, hi], "demo_episodes": len(demo),
               "reference_episodes": half,
               "rollout_seeds": seeds, "rollout_causes": causes, "blocks": report,
               "seconds": round(time.perf_counter() - t0, 1)}
    if a.out:
        from tacdex.runstate import atomic_write_json

        atomic_write_json(summary, a.out)


if __name__ == "__main__":
    main()
