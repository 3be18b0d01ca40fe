"""Which tactile quantity tells the touch task's hidden variable, frame by frame, offline.

On a replay buffer of sort demonstrations (its `privileged[0]` is the heavy flag), for the
frames at fixed episode steps around the weighing and the carry, a ridge read-out
(standardised inputs, 5 folds by episode) of:

- the core's net force (palm frame), and its vertical component alone;
- the net force averaged over the last K frames (the policy's net-force input), with a
  threshold at the midpoint of the class means at each step;
- the per-sensor net forces, the raw counts summed per pad, the flat forces;
- the world-frame vertical load of the pads in contact (`load.z`, what the expert weighs by);
- with `--encoder LABEL=NAME:CHECKPOINT` (repeatable), a tactile encoder's feature vector (the
  input a policy's U-Net gets from it): NAME as `tacdex.models.build_tactile_encoder` (ours,
  no_cr, ...), CHECKPOINT a `tacdex pretrain` best.pt, or empty for the untrained encoder (the
  no-pretraining control). This compares pretrainings by what their features carry of the
  hidden variable, in a minute, before a closed-loop policy is trained on each.

    python -m tacdex.experiments.touch_quantities --data out/exp/sort100_dart.zarr
    python -m tacdex.experiments.touch_quantities --data out/exp/sort1000_ydart.zarr \
        --encoder ours=ours:out/s13/pre_sort/best.pt --encoder no-pre=ours:

Prints accuracies (the share of frames whose class the read-out gets right; the majority
class is printed beside them).
"""
from __future__ import annotations

import argparse

import numpy as np

from tacdex.experiments.decision_probe import ridge_accuracy


def parse_encoder(spec: str) -> tuple[str, str, str]:
    label, eq, rest = spec.partition("=")
    name, colon, ckpt = rest.partition(":")
    if not (eq and colon and label and name):
        raise SystemExit(f"--encoder {spec!r}: expected LABEL=NAME:CHECKPOINT (CHECKPOINT may be empty)")
    return label, name, ckpt


def encoder_features(name: str, ckpt: str, hand, joints: np.ndarray, raw: np.ndarray, chunk: int = 512) -> np.ndarray:
    """The encoder's output (N, F) on these frames, in eval mode (seed 0 for an untrained one)."""
    import torch

    from tacdex.models import build_tactile_encoder
    from tacdex.policy.obs_encoder import TactileFeaturizer
    from tacdex.tactile import to_torch

    torch.manual_seed(0)
    enc = build_tactile_encoder(name, **({"pretrained": ckpt} if ckpt else {})).eval()
    fz = TactileFeaturizer(enc.input_keys, hand)
    out = []
    with torch.inference_mode():
        for s in range(0, len(joints), chunk):
            f = fz(joints[s:s + chunk], raw[s:s + chunk])
            out.append(enc(to_torch({k: np.ascontiguousarray(f[k], dtype=np.float32) for k in fz.keys})).numpy())
    return np.concatenate(out).astype(np.float64)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="replay buffer (zarr) of sort demonstrations")
    p.add_argument("--windows", default="1,2,4,8,16")
    p.add_argument("--encoder", action="append", default=[], metavar="LABEL=NAME:CHECKPOINT",
                   help="add a tactile encoder's features as a read-out (empty CHECKPOINT: untrained)")
    a = p.parse_args()
    encoders = [parse_encoder(e) for e in a.encoder]

    import tacdex
    from tacdex.data.replay_buffer import ReplayBuffer
    from tacdex.policy import net_force_input

    buf = ReplayBuffer.open(a.data, verify=False)
    ends = np.asarray(buf.episode_ends)
    starts = np.r_[0, ends[:-1]]
    joints, raw = buf["joints"][:].astype(np.float64), buf["raw_force"][:].astype(np.float64)
    heavy = buf["privileged"][:, 0] > 0.5
    episode = np.searchsorted(ends, np.arange(len(joints)), side="right")
    step = np.arange(len(joints)) - starts[episode]
    hand = tacdex.load_hand()
    arm = buf["arm_pose"][:]
    values = net_force_input.frame_values(hand, joints, raw, arm)

    print(f"{buf.n_episodes} episodes, heavy {heavy[starts].mean():.2f} of them")
    for lo, hi, name in ((38, 45, "weighing, steps 38-44"), (46, 60, "carry, steps 46-59")):
        sel = (step >= lo) & (step < hi)
        f = hand.featurize(joints[sel], raw[sel], keys=["sensor_net_force", "flat_force"])
        n = int(sel.sum())
        inputs = {
            "net force (3)": values[sel, :3],
            "net force z (1)": values[sel, 2:3],
            "per-sensor net force (24)": f["sensor_net_force"].reshape(n, -1),
            "raw counts summed per pad (24)": raw[sel].reshape(n, hand.num_sensors, -1, 3).sum(2).reshape(n, -1),
            "flat forces (360)": f["flat_force"].reshape(n, -1),
            "load.z, world frame (1)": values[sel, 6:7],
        }
        for label, enc_name, ckpt in encoders:
            X = encoder_features(enc_name, ckpt, hand, joints[sel], raw[sel])
            inputs[f"encoder {label} ({X.shape[1]})"] = X
        print(f"{name}: {n} frames; ridge read-out accuracy at L2 1 / 0.1 / 0.01")
        for label, X in inputs.items():
            accs = " ".join(f"{ridge_accuracy(X, heavy[sel], episode[sel], lam):.3f}" for lam in (1.0, 0.1, 0.01))
            print(f"  {label:32s} {accs}")
    print("net force z averaged over the last K frames, midpoint threshold per step")
    steps = (36, 40, 44, 46, 50, 56)
    print("  K   " + " ".join(f"step {s:>3d}" for s in steps))
    for K in (int(k) for k in a.windows.split(",")):
        m = net_force_input.episode_windowed_mean(values, ends, K)[:, 2]
        row = []
        for s in steps:
            sel = step == s
            thr = (m[sel & heavy].mean() + m[sel & ~heavy].mean()) / 2
            row.append(f"{np.mean((m[sel] < thr) == heavy[sel]):8.2f}")
        print(f"  {K:<3d} " + " ".join(row))


if __name__ == "__main__":
    main()
