"""How readable is a touch task's hidden variable from each input, by a linear classifier?

Fits an L2-regularised, standardised logistic regression on the training demonstrations'
inputs at one episode step and scores it on held-out demonstrations. The label is the first
entry of the task's privileged vector (sort: heavy; ridge: horizontal ridge). Inputs, each
averaged over the last `frames` frames of the episode as the net-force input is:

- `net force`: the policy's net-force input (palm-frame force and torque, world-frame load);
- `summed touch`: that, plus every pad's summed counts (8 pads x 3 axes): every quantity
  that adds the taxels up. On a task decided by *where* the touch is, it should be near chance;
- `taxel pattern`: the normal counts of all 120 taxels, as read (no sum);
- `thumb line ratio`: the ridge expert's one number from the thumb tip pad's pattern
  (`sim.tasks.ridge.line_ratio`: the spread of its pressure along the vertical against the
  horizontal, from the counts and the taxels' world positions by forward kinematics);
- `joints`, `wrist pose`: proprioception.

Each input is read by a linear classifier and, with `--mlp`, by a one-hidden-layer network too:
a pattern whose place on the pad varies (ridge) is not linear in the counts.

This is the floor a policy's touch pathway should reach: if an input separates the classes
linearly on unseen episodes while a policy trained on it is at chance, the policy has not
learned to read the cue it is given.

    python -m tacdex.experiments.touch_readout --train out/exp/sort1000_ydart.zarr --test out/exp/sort_ydart_heldout.zarr --steps 36,40,44
    python -m tacdex.experiments.touch_readout --train out/bench/demos/ridge.zarr --held-out-fraction 0.25 --steps 40,44 --mlp
"""
from __future__ import annotations

import argparse
from typing import Optional

import numpy as np

from tacdex.geometry import quat_matrices
from tacdex.policy import net_force_input


def _windowed(buf, values: np.ndarray, frames: int) -> np.ndarray:
    return net_force_input.episode_windowed_mean(values, buf.episode_ends, frames)


def inputs_at(buf, step: int, frames: int, episodes: Optional[np.ndarray] = None, hand=None) -> tuple[dict, np.ndarray]:
    """{input name: (E, D)} at `step` of each episode (those in `episodes`, default all) and
    the labels (E,) bool."""
    ends = np.asarray(buf.episode_ends)
    starts = np.r_[0, ends[:-1]]
    keep = np.arange(len(ends)) if episodes is None else np.asarray(episodes)
    too_short = [int(e) for e in keep if ends[e] - starts[e] <= step]
    if too_short:
        raise ValueError(f"step {step} is past the end of episodes {too_short[:5]}: choose an earlier step")
    at = starts[keep] + step
    label = np.asarray(buf["privileged"])[at, 0] > 0.5
    raw = np.asarray(buf["raw_force"], dtype=np.float64)  # (N, T, 3)
    n = len(raw)
    if hand is None:
        from tacdex.policy.obs_encoder import default_hand

        hand = default_hand()
    per_pad = np.concatenate([raw[:, s:s + k].sum(axis=1) for s, k in hand.sensor_taxels], axis=1)  # (N, 8 * 3)
    net = net_force_input.buffer_input(buf, frames, hand=hand)[at]
    ratio = thumb_line_ratio(hand, np.asarray(buf["joints"])[at], raw[at], np.asarray(buf["arm_pose"])[at])
    x = {"net force": net,
         "summed touch": np.concatenate([net, _windowed(buf, per_pad, frames)[at]], axis=1),
         "taxel pattern": _windowed(buf, raw[:, :, 2].reshape(n, -1), frames)[at],
         "thumb line ratio": ratio[:, None],
         "joints": np.asarray(buf["joints"])[at], "wrist pose": np.asarray(buf["arm_pose"])[at]}
    return x, label


def thumb_line_ratio(hand, joints: np.ndarray, raw: np.ndarray, arm_pose: np.ndarray) -> np.ndarray:
    """(E,) the ridge expert's line ratio of the thumb tip pad in each frame (0 without contact)."""
    from tacdex.sim.tasks.ridge import PAD, line_ratio

    first, count = hand.sensor_taxels[hand.sensor_names.index(PAD)]
    xyz = np.asarray(hand.featurize(np.ascontiguousarray(joints, np.float64), np.ascontiguousarray(raw, np.float64),
                                    keys=["taxel_xyz"])["taxel_xyz"], np.float64)[:, first:first + count]
    rot = quat_matrices(arm_pose[:, 3:7])  # hand base -> world
    world = np.einsum("nij,ntj->nti", rot, xyz)
    out = np.array([line_ratio(r[first:first + count, 2], w) for r, w in zip(raw, world)])
    return np.nan_to_num(out, nan=0.0)


def logistic(xtr, ytr, xte, yte, l2: float, iters: int = 3000) -> tuple[float, float]:
    """(held-out accuracy, training accuracy) of a standardised logistic regression."""
    mu, sd = xtr.mean(0), xtr.std(0) + 1e-9
    a, b = (xtr - mu) / sd, (xte - mu) / sd
    w, c = np.zeros(a.shape[1]), 0.0
    y = ytr.astype(float)
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-(a @ w + c)))
        w -= 0.5 * (a.T @ (p - y) / len(y) + l2 * w)
        c -= 0.5 * float(np.mean(p - y))
    return float(np.mean((b @ w + c > 0) == yte)), float(np.mean((a @ w + c > 0) == ytr))


def mlp(xtr, ytr, xte, yte, hidden: int = 64, steps: int = 400, weight_decay: float = 1e-2, seed: int = 0) -> tuple[float, float]:
    """(held-out accuracy, training accuracy) of a one-hidden-layer ReLU network on
    standardised inputs (full-batch AdamW)."""
    import torch

    mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
    a = torch.tensor((xtr - mu) / sd, dtype=torch.float32)
    b = torch.tensor((xte - mu) / sd, dtype=torch.float32)
    y = torch.tensor(ytr, dtype=torch.float32)
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(a.shape[1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2, weight_decay=weight_decay)
    for _ in range(steps):
        opt.zero_grad()
        torch.nn.functional.binary_cross_entropy_with_logits(net(a)[:, 0], y).backward()
        opt.step()
    with torch.no_grad():
        return float(np.mean((net(b)[:, 0] > 0).numpy() == yte)), float(np.mean((net(a)[:, 0] > 0).numpy() == ytr))


def readout(train, test, steps, frames: int = 8, l2: float = 0.01, held_out_fraction: float = 0.0, progress=print,
            with_mlp: bool = False) -> list[dict]:
    """One row per (step, input). `train`/`test` are replay buffers; with `test` None the last
    `held_out_fraction` of `train`'s episodes are held out."""
    if test is None:
        if not 0 < held_out_fraction < 1:
            raise ValueError(f"without a test buffer, held_out_fraction must be in (0, 1), got {held_out_fraction}")
        e = len(train.episode_ends)
        cut = int(round(e * (1 - held_out_fraction)))
        tr_eps, te_eps, test = np.arange(cut), np.arange(cut, e), train
    else:
        tr_eps = te_eps = None
    rows = []
    for step in steps:
        xtr, ytr = inputs_at(train, step, frames, tr_eps)
        xte, yte = inputs_at(test, step, frames, te_eps)
        for name in xtr:
            for model in ("linear", "mlp") if with_mlp else ("linear",):
                fit_fn = mlp if model == "mlp" else lambda *x: logistic(*x, l2)
                held, fit = fit_fn(xtr[name], ytr, xte[name], yte)
                rows.append({"step": int(step), "input": name, "model": model, "held_out": round(held, 3), "train": round(fit, 3),
                             "n_train": int(len(ytr)), "n_held_out": int(len(yte)), "width": int(xtr[name].shape[1]),
                             "majority_held_out": round(float(max(yte.mean(), 1 - yte.mean())), 3)})
                progress(f"step {step}: {name:16s} {model:6s} held-out {held:.2f} (train {fit:.2f}; majority {rows[-1]['majority_held_out']:.2f})")
    return rows


def main() -> None:
    from tacdex.data.replay_buffer import ReplayBuffer

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--train", required=True, help="replay buffer of the training demonstrations")
    p.add_argument("--test", help="replay buffer of held-out demonstrations")
    p.add_argument("--held-out-fraction", type=float, default=0.0, help="without --test: hold out this last fraction of --train's episodes")
    p.add_argument("--steps", default="36,40,44")
    p.add_argument("--frames", type=int, default=8, help="the window of every input (tactile.net_force_frames)")
    p.add_argument("--l2", type=float, default=0.01)
    p.add_argument("--mlp", action="store_true", help="also read each input with a one-hidden-layer network")
    p.add_argument("--out", help="also write the rows as JSON here")
    a = p.parse_args()
    train = ReplayBuffer.open(a.train, verify=False)
    test = ReplayBuffer.open(a.test, verify=False) if a.test else None
    rows = readout(train, test, [int(s) for s in a.steps.split(",")], a.frames, a.l2, a.held_out_fraction,
                   progress=lambda line: print(line, flush=True), with_mlp=a.mlp)
    if a.out:
        from tacdex.runstate import atomic_write_json

        atomic_write_json(rows, a.out)


if __name__ == "__main__":
    main()
