"""Offline probe: does a privileged policy's predicted action chunk depend on a binary entry of
its privileged state? On training windows at chosen episode steps, the chunk is sampled with
the true value and with the value flipped (1 - v), from the same noise. If the two agree, the
policy has not learnt to use the variable; if they differ but closed-loop episodes still fail,
the failure is in closed loop (drift), not in what was learnt.

    python -m tacdex.experiments.privileged_flag_flip --policy out/exp/priv/policy --data out/exp/sort100.zarr \\
        --flag 0 --action-dim 1 --steps 32,40,44,48

prints, per step, the mean of the demonstrations' action at the chunk's end, and of the
policy's with the true and the flipped flag, each signed by the flag (+ for 1, - for 0), and
the share of windows where the policy's sign matches the flag's.
"""
from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True)
    p.add_argument("--data", required=True, help="the replay buffer (zarr) the policy was trained on")
    p.add_argument("--flag", type=int, default=0, help="index of the binary entry in the privileged state")
    p.add_argument("--action-dim", type=int, default=1, help="action dim to compare (1: wrist y)")
    p.add_argument("--steps", default="32,40,44,48", help="episode steps (the window's current frame)")
    p.add_argument("--episodes", type=int, default=40)
    a = p.parse_args()

    import torch

    from tacdex.data.replay_buffer import ReplayBuffer
    from tacdex.policy.policy import Policy
    from tacdex.policy.train import policy_dataset

    torch.set_num_threads(1)
    model = Policy.load(a.policy).model.eval()
    d = model.cfg.diffusion
    ds = policy_dataset(model.cfg, ReplayBuffer.open(a.data))
    starts = np.concatenate([[0], ds.episode_ends[:-1]])
    current = ds.indices[:, 0] - ds.indices[:, 2] + d.n_obs_steps - 1  # buffer index of each window's current frame
    for step in (int(s) for s in a.steps.split(",")):
        rows = [np.flatnonzero(current == starts[e] + step)[0] for e in range(min(a.episodes, len(starts)))]
        raw = torch.utils.data.default_collate([ds[i] for i in rows])
        obs = {"proprio": raw["proprio"], "privileged": raw["privileged"]}
        flipped = dict(obs, privileged=raw["privileged"].clone())
        flipped["privileged"][..., a.flag] = 1 - flipped["privileged"][..., a.flag]
        sign = np.where(raw["privileged"][:, -1, a.flag].numpy() > 0.5, 1.0, -1.0)
        with torch.no_grad():
            ends = [model.sample(model.global_cond(o), generator=torch.Generator().manual_seed(0))[:, -1, a.action_dim].numpy()
                    for o in (obs, flipped)]
        demo = raw["action"][:, -1, a.action_dim].numpy()
        print(f"step {step}: demonstrations {np.mean(sign * demo):+.3f}, policy {np.mean(sign * ends[0]):+.3f}, "
              f"flag flipped {np.mean(sign * ends[1]):+.3f}; policy's sign right {np.mean(np.sign(ends[0]) == sign):.2f}")


if __name__ == "__main__":
    main()
