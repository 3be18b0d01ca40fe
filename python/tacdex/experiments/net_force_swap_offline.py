"""Offline: does a trained sort policy's carry follow the net-force input, or something else?

On the training windows whose current frame is a fixed episode step (44-56: the weighing's
end and the carry's start), the policy's predicted wrist y at the chunk's end is compared
with the side of the heavy flag; then each window's net-force input is replaced by the mean
input of the other class and the prediction repeated. A policy that decides by touch
changes side; one that has memorised its demonstrations by other inputs does not.

    python -m tacdex.experiments.net_force_swap_offline --policy out/s6/proprio_nf8_g8 --data out/exp/sort100_dart.zarr

Policies without the net-force input get the first comparison only.
"""
from __future__ import annotations

import argparse

import numpy as np
import torch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True)
    p.add_argument("--data", required=True, help="the sort replay buffer the policy was trained on")
    p.add_argument("--episodes", type=int, default=60)
    p.add_argument("--steps", default="44,46,50,56")
    a = p.parse_args()

    from tacdex.data.replay_buffer import ReplayBuffer
    from tacdex.policy import Policy
    from tacdex.policy.train import make_batch, policy_dataset

    torch.set_num_threads(1)
    pol = Policy.load(a.policy, jit=False)
    m, cfg = pol.model, pol.cfg
    d = cfg.diffusion
    buf = ReplayBuffer.open(a.data, verify=False)
    k = cfg.tactile.net_force_frames
    ds = policy_dataset(cfg, buf, keys=("privileged",))  # the heavy flag, a label here
    starts = np.r_[0, ds.episode_ends[:-1]]
    current = np.array([r[0] - r[2] + d.n_obs_steps - 1 for r in ds.indices])  # buffer index of each window's current frame
    n_ep = min(a.episodes, len(starts))

    def predict(obs):
        with torch.no_grad():
            return m.sample(m.global_cond(obs), generator=torch.Generator().manual_seed(0))[:, -1, 1].numpy()

    for step in (int(s) for s in a.steps.split(",")):
        raw = torch.utils.data.default_collate([ds[np.where(current == starts[e] + step)[0][0]] for e in range(n_ep)])
        heavy = raw.pop("privileged")[:, -1, 0].numpy() > 0.5
        obs = make_batch(raw, pol.inputs, pol.featurizer, torch.device("cpu"))["obs"]
        side = np.where(heavy, 1, -1)
        y = predict(obs)
        line = f"step {step}: right side {np.mean(np.sign(y) == side):.2f} (towards its zone {np.mean(side * y):+.3f} m)"
        if k:
            swapped = dict(obs)
            nf = obs["net_force"].clone()
            hv = torch.from_numpy(heavy)
            nf[hv], nf[~hv] = obs["net_force"][~hv].mean(0), obs["net_force"][hv].mean(0)
            swapped["net_force"] = nf
            y2 = predict(swapped)
            line += f"; with the other class's net force: right side {np.mean(np.sign(y2) == side):.2f} ({np.mean(side * y2):+.3f} m)"
        print(line, flush=True)


if __name__ == "__main__":
    main()
