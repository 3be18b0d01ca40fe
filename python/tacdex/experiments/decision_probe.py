"""Where a touch task's hidden variable is lost between the taxels and a trained policy's decision.

A policy that goes to a zone at chance on a touch task may fail at any of three places. Each
subcommand measures one, on a replay buffer of the task's demonstrations (the label is the first
entry of the privileged vector: ridge's horizontal ridge, sort's heavy block):

- `features`: two linear read-outs (5 folds by episode) of the encoder's node embeddings at each
  step, flattened and per pad, of each pad's contact moments, and of a trained policy's tactile
  block (what its U-Net is given), with that block's scale: a ridge regression (standardised
  inputs; whether the information is there at all) and the nearest class mean (whether a
  gradient finds it first). Says whether the information survives the encoder and the
  policy's projection, and in what form.
- `teacher-forced`: the policy is fed a demonstration's own observations up to step S and the
  side its chunk planned at S heads to (the sign of its y drift) is compared with the label. On
  training demonstrations this says whether the policy learnt the decision at all, apart from the
  states its own rollouts reach.

    python -m tacdex.experiments.decision_probe features --data out/bench/demos/ridge.zarr \\
        --pretrained out/bench/pretrain/canonical-lf+nf/best.pt --policy out/s20/e_ln_3000 --steps 32,40,44
    python -m tacdex.experiments.decision_probe teacher-forced --data out/bench/demos/ridge.zarr \\
        --policy out/s20/e_ln_3000 --episodes 0:40 --step 40
"""
from __future__ import annotations

import argparse
from typing import Optional

import numpy as np


def ridge_accuracy(X: np.ndarray, y: np.ndarray, group: np.ndarray, l2: float, folds: int = 5) -> float:
    """Held-out accuracy of a ridge-regression classifier on standardised X, folds by `group`
    (the episode). Solved in the dual when there are more features than training rows."""
    acc = []
    for k in range(folds):
        te = group % folds == k
        tr = ~te
        if not te.any() or not tr.any():
            continue
        mu, sd = X[tr].mean(0), X[tr].std(0) + 1e-8
        Z = np.c_[(X - mu) / sd, np.ones(len(X))]
        A, t, r = Z[tr], 2.0 * y[tr] - 1.0, l2 * tr.sum()
        if A.shape[1] > A.shape[0]:
            w = A.T @ np.linalg.solve(A @ A.T + r * np.eye(A.shape[0]), t)
        else:
            w = np.linalg.solve(A.T @ A + r * np.eye(A.shape[1]), A.T @ t)
        acc.append(float(np.mean((Z[te] @ w > 0) == y[te])))
    return float(np.mean(acc))


def class_means_accuracy(X: np.ndarray, y: np.ndarray, group: np.ndarray, folds: int = 5) -> float:
    """Held-out accuracy of the nearest-class-mean read-out of standardised X (the direction
    between the two classes' means, threshold half-way), folds by `group`. It is what a gradient
    finds first: a label the class means do not separate is read only through the features'
    covariance, which a policy trained end to end learns slowly, or never before it memorises."""
    acc = []
    for k in range(folds):
        te = group % folds == k
        tr = ~te
        if not te.any() or not tr.any() or y[tr].all() or not y[tr].any():
            continue
        Z = (X - X[tr].mean(0)) / (X[tr].std(0) + 1e-8)
        m1, m0 = Z[tr][y[tr]].mean(0), Z[tr][~y[tr]].mean(0)
        acc.append(float(np.mean((Z[te] @ (m1 - m0) > 0.5 * (m1 + m0) @ (m1 - m0)) == y[te])))
    return float(np.mean(acc))


def _episode_steps(buf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ends = np.asarray(buf.episode_ends)
    starts = np.r_[0, ends[:-1]]
    episode = np.searchsorted(ends, np.arange(int(ends[-1])), side="right")
    return starts, episode, np.arange(int(ends[-1])) - starts[episode]


def feature_readouts(buf, steps, pretrained: Optional[str] = None, policy_dir: Optional[str] = None,
                     l2s=(0.1, 0.01, 0.001)) -> list[dict]:
    """One row per (step, input): the best held-out accuracy over `l2s` and each one."""
    import torch

    import tacdex
    from tacdex.models import build_tactile_encoder
    from tacdex.policy.obs_encoder import TactileFeaturizer
    from tacdex.tactile import to_torch

    hand = tacdex.load_hand()
    starts, episode, step = _episode_steps(buf)
    joints, raw = np.asarray(buf["joints"], np.float64), np.asarray(buf["raw_force"], np.float64)
    label = np.asarray(buf["privileged"])[:, 0] > 0.5
    torch.manual_seed(0)
    enc = build_tactile_encoder("ours", readout="contact_moments", **({"pretrained": pretrained} if pretrained else {})).eval()
    fz = TactileFeaturizer(enc.input_keys, hand)
    policy = None
    if policy_dir:
        from tacdex.policy import Policy

        policy = Policy.load(policy_dir)
    rows = []
    for s in steps:
        sel = step == s
        if not sel.any():
            raise ValueError(f"step {s} is past the end of every episode")
        feats = fz(joints[sel], raw[sel])
        tac = to_torch({k: np.ascontiguousarray(feats[k], dtype=np.float32) for k in fz.keys})
        with torch.inference_mode():
            frozen = enc.frozen_features(tac).numpy().astype(np.float64)
        n, width = len(frozen), enc.gat.num_nodes * enc.node_dim  # [embeddings | moments]
        nodes = frozen[:, :width].reshape(n, enc.gat.num_nodes, enc.node_dim)
        inputs = {"node embeddings, flattened": nodes.reshape(n, -1),
                  "each pad's contact moments": frozen[:, width:],
                  "node embeddings, each pad's max": np.concatenate([nodes[:, a:a + k].max(1) for a, k in hand.sensor_taxels], 1),
                  f"node embeddings, {hand.sensor_names[0]} pad": nodes[:, hand.sensor_taxels[0][0]:sum(hand.sensor_taxels[0])].reshape(n, -1),
                  "raw counts (flat)": raw[sel].reshape(n, -1)}
        block_std = None
        if policy is not None and policy.featurizer is not None:
            pf = policy.featurizer(joints[sel], raw[sel])
            ptac = to_torch({k: np.ascontiguousarray(pf[k], dtype=np.float32) for k in policy.featurizer.keys})
            with torch.inference_mode():
                z = policy.model.obs_encoder.tactile_block(ptac).numpy().astype(np.float64)
            inputs["the policy's tactile block"] = z
            block_std = float(z.std(0).mean())
        for name, X in inputs.items():
            accs = [ridge_accuracy(X, label[sel], episode[sel], l2) for l2 in l2s]
            rows.append({"step": int(s), "input": name, "width": int(X.shape[1]), "best": max(accs),
                         "by_l2": dict(zip(map(float, l2s), accs)),
                         "class_means": class_means_accuracy(X, label[sel], episode[sel]),
                         **({"block_std": block_std} if name == "the policy's tactile block" else {})})
    return rows


def teacher_forced(policy, buf, episodes, step: int) -> dict:
    """The side (sign of the planned chunk's y drift) the policy plans at `step` when fed each
    episode's own observations, against the label."""
    starts, _, _ = _episode_steps(buf)
    ends = np.asarray(buf.episode_ends)
    label = np.asarray(buf["privileged"])[:, 0] > 0.5
    keys = policy.observation_keys
    rows = []
    for e in episodes:
        s0 = int(starts[e])
        if s0 + step >= ends[e]:
            raise ValueError(f"episode {e} has no step {step}")
        policy.reset(int(e))
        for k in range(step + 1):
            a = policy.act({key: np.asarray(buf[key][s0 + k]) for key in keys})
        chunk = np.array([a, *policy.actions])
        drift = float(chunk[-1, 1] - chunk[0, 1])
        rows.append({"episode": int(e), "label": bool(label[s0]), "drift_m": round(drift, 4), "right": (drift > 0) == bool(label[s0])})
    return {"step": step, "right": sum(r["right"] for r in rows), "n": len(rows), "episodes": rows}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("features", help="linear read-outs of the encoder's embeddings and a policy's tactile block")
    f.add_argument("--data", required=True)
    f.add_argument("--pretrained", help="the encoder checkpoint (empty: untrained)")
    f.add_argument("--policy", help="a training run's folder or policy directory: also read its tactile block")
    f.add_argument("--steps", default="32,40,44")
    t = sub.add_parser("teacher-forced", help="the side a policy plans when fed demonstrations' observations")
    t.add_argument("--data", required=True)
    t.add_argument("--policy", required=True)
    t.add_argument("--episodes", default="0:40", help="A:B (half-open)")
    t.add_argument("--step", type=int, default=40)
    a = p.parse_args(argv)

    from tacdex.data.replay_buffer import ReplayBuffer

    buf = ReplayBuffer.open(a.data, verify=False)
    if a.cmd == "features":
        for r in feature_readouts(buf, [int(s) for s in a.steps.split(",")], a.pretrained, a.policy):
            extra = f", block std {r['block_std']:.3f}" if "block_std" in r else ""
            print(f"step {r['step']:3d}  {r['input']:34s} ({r['width']:5d}): ridge {r['best']:.2f} "
                  f"(L2 {' / '.join(f'{v:.2f}' for v in r['by_l2'].values())}), class means {r['class_means']:.2f}{extra}")
    else:
        from tacdex.policy import Policy

        lo, hi = (int(v) for v in a.episodes.split(":"))
        r = teacher_forced(Policy.load(a.policy), buf, range(lo, min(hi, buf.n_episodes)), a.step)
        print(f"teacher-forced at step {r['step']}: planned side right {r['right']}/{r['n']}")


if __name__ == "__main__":
    main()
