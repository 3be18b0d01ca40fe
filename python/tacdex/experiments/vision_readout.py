"""Can the policy's camera encoder read a perception task's hidden state from one frame?

Trains the policy's own vision encoder (the CPU preset's, or any `vision.*` override) from
scratch with a linear head on the training demonstrations' frames, then reads the task's
privileged vector from the encoder's features by a ridge regression and scores it on held-out
demonstrations. The encoder is trained on one of these targets (`--target`):

- `privileged`: the simulator's state itself (a diagnostic: what the image can carry);
- `future-motion`: the demonstrations' own coming wrist motion (displacement and turn 5, 15
  and 30 steps ahead and to the episode's end): no simulator state, so an encoder a real
  demonstration set can give;
- `byol`: self-supervised BYOL on the camera frames (`tacdex.pretrain.byol`, random crops and
  blur), no labels at all;
- `autoencoder`: a keypoint autoencoder, no labels at all: the encoder's spatial-softmax
  keypoints, drawn as blobs, must rebuild the crop at a quarter of its area. Whatever moves
  in the frames must then be followed by a keypoint, so an angle shown by where a mark is
  (the bottle's label, the arrow's head) becomes linear in the features. Its projection to
  the features stays random unless `--whiten-projection` sets it to the keypoints' whitening
  (on reorient the random one did as well in closed loop: results/reorient, session 28);
- `autoencoder+motion`: both of the label-free signals a demonstration set holds at once, the
  reconstruction and the coming wrist motion regressed from the same keypoints through the
  projection (so the projection is trained too).

Beside the R^2 of every privileged column it reports what the task's decision needs, where
the task has one:

- reorient: the turn left to do (target yaw minus the bottle's yaw): the sign's accuracy and
  the median error in degrees, over all frames and over each episode's first frames (before
  the hand covers the bottle);
- flip: the cap's doubled yaw (its oval rim), as an angle error in degrees.

It separates the two reasons a vision policy can fail a perception task: if this probe reads
the decision from the image on unseen episodes and the policy does not act on it, the policy
is the limit; if the probe cannot read it either, the image or the encoder is.

    python -m tacdex.experiments.vision_readout --data out/bench/demos/reorient.zarr --task reorient --steps 2000
    python -m tacdex.experiments.vision_readout --data out/bench/demos/reorient.zarr --task reorient \
        --target future-motion --save-encoder out/reorient_camera.pt   # then vision.resnet_weights=..., vision.freeze=true
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np
import torch
from torch import nn

from tacdex import config_overrides
from tacdex.data.logs import open_data
from tacdex.data.replay_buffer import split_episodes
from tacdex.policy.config import CPU_POLICY, VisionConfig
from tacdex.policy.frozen_cache import whitening_basis
from tacdex.policy.vision import build_vision, pixel_grid
from tacdex.sim.tasks import task_class
from tacdex.sim.tasks.base import yaw_of

#: the CPU preset's camera encoder
CPU_VISION = config_overrides.apply_overrides(VisionConfig(), [(k, v) for k, v in CPU_POLICY if k.startswith("vision.")], root="vision")
#: frames from an episode's start counted as "first" (the hand has not yet reached the object)
FIRST_FRAMES = 10
#: the sign of a turn is scored only where more than this is left to turn
TURN_LEFT_DEG = 15.0


def _angle(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.arctan2(s, c)


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.rad2deg(a) + 180.0) % 360.0 - 180.0


def reorient_turn(priv: np.ndarray) -> np.ndarray:
    """(N, 7) privileged -> the turn left to do, radians in (-pi, pi]."""
    return np.deg2rad(_wrap_deg(_angle(priv[:, 5], priv[:, 6]) - _angle(priv[:, 3], priv[:, 4])))


@dataclass(frozen=True)
class Decision:
    """A task's decision variable as an angle, and how to report it."""
    name: str
    angle: Callable[[np.ndarray], np.ndarray]  # (N, P) privileged -> (N,) radians
    signed: bool  # report the sign's accuracy (a turn's direction)


DECISIONS = {
    "reorient": Decision("turn left to do", reorient_turn, True),
    "flip": Decision("cap doubled yaw", lambda p: _angle(p[:, 3], p[:, 4]), False),
}


class Readout(nn.Module):
    def __init__(self, vision_cfg: VisionConfig, out_dim: int):
        super().__init__()
        self.vision = build_vision(vision_cfg)
        self.head = nn.Linear(self.vision.out_dim, out_dim)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        return self.head(self.vision(img))


def targets(priv: np.ndarray, decision: Optional[Decision]) -> np.ndarray:
    """Regression targets: the privileged columns, then cos/sin of the decision angle."""
    cols = [priv]
    if decision is not None:
        a = decision.angle(priv)
        cols.append(np.stack([np.cos(a), np.sin(a)], axis=1))
    return np.concatenate(cols, axis=1).astype(np.float32)


def _rows(ends: np.ndarray, episodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices of `episodes` and each frame's step within its episode."""
    starts = np.r_[0, ends[:-1]]
    idx = [np.arange(starts[e], ends[e]) for e in episodes]
    return np.concatenate(idx), np.concatenate([np.arange(len(i)) for i in idx])


#: how far ahead (control steps) the future-motion target looks, besides the episode's end
HORIZONS = (5, 15, 30)


def wrist_yaw(arm_pose: np.ndarray) -> np.ndarray:
    """(N, 7) [xyz | wxyz] -> (N,) the heading of the wrist's x axis in the world's xy plane."""
    return np.array([yaw_of(q) for q in arm_pose[:, 3:7]])


def future_motion(arm_pose: np.ndarray, ends: np.ndarray, horizons=HORIZONS) -> np.ndarray:
    """(N, 4 * (len(horizons) + 1)): the wrist's displacement and turn (dx, dy, dz, dyaw) from
    each frame to `h` steps later (held at the episode's end) and to the episode's end. From the
    demonstrations' own motion only: no simulator state."""
    out = []
    start = 0
    for end in ends:
        pos = arm_pose[start:end, :3]
        yaw = np.unwrap(wrist_yaw(arm_pose[start:end]))
        n = end - start
        cols = []
        for h in list(horizons) + [None]:
            j = np.full(n, n - 1) if h is None else np.minimum(np.arange(n) + h, n - 1)
            cols.append(np.concatenate([pos[j] - pos, (yaw[j] - yaw)[:, None]], axis=1))
        out.append(np.concatenate(cols, axis=1))
        start = end
    return np.concatenate(out).astype(np.float32)


TARGETS = ("privileged", "future-motion", "byol", "autoencoder", "autoencoder+motion")
#: autoencoder+motion: the weight of the coming-motion regression (standardised targets, MSE
#: about 0.5 early on) beside the reconstruction (MSE on [0, 1] pixels, about 0.02), so that
#: neither term drowns the other's gradient at the keypoints
MOTION_WEIGHT = 0.03


class _ImageKey(nn.Module):
    """The camera resnet behind the dict input that `tacdex.pretrain.byol.BYOL` feeds."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net, self.out_dim = net, net.out_dim

    def forward(self, d: dict) -> torch.Tensor:
        return self.net(d["tactile_image"])


def _images(images: np.ndarray, rows: np.ndarray) -> torch.Tensor:
    """(B, 3, H, W) float frames in [0, 255] from the buffer's (N, H, W, 3) uint8."""
    return torch.from_numpy(images[rows]).permute(0, 3, 1, 2).float()


def _step_done(opt, loss: torch.Tensor, label: str, step: int, steps: int, t0: float, progress: bool) -> None:
    opt.zero_grad()
    loss.backward()
    opt.step()
    if progress and (step % 100 == 0 or step == steps - 1):
        print(f"\rvision readout ({label}): step {step + 1}/{steps} loss {loss.item():.3f} ({time.time() - t0:.0f} s)",
              end="", flush=True)


def _byol_steps(model: "Readout", images: np.ndarray, rows: np.ndarray, steps: int, batch: int, lr: float,
                rng: np.random.Generator, progress: bool) -> None:
    """Self-supervised BYOL on the camera frames (no labels): two augmented views of each
    random 84 x 84 crop, the online resnet regressing the moving-average target's projection."""
    from tacdex.pretrain.byol import BYOL, BYOLConfig

    cfg = BYOLConfig(crop_p=1.0, crop_scale=(0.8, 1.0), out_dim=model.vision.out_dim)
    byol = BYOL(_ImageKey(model.vision[-1]), cfg)  # mean 0, std 1: the resnet normalises itself
    params = list(byol.online.parameters()) + list(byol.projector.parameters()) + list(byol.predictor.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    crop = model.vision[0].train()
    t0 = time.time()
    byol.train()
    for step in range(steps):
        _step_done(opt, byol.loss(crop(_images(images, rng.choice(rows, batch)))), "byol", step, steps, t0, progress)
        byol.update_target()


#: the autoencoder reconstructs the crop downsampled by this factor on each side (1: full size,
#: where the bottle's label and the lid's stripe cover 4x the pixels they do at 2)
AE_DOWNSAMPLE = 2
#: the width of the blob each keypoint is drawn as, in the keypoints' [-1, 1] coordinates
AE_BLOB_SIGMA = 0.08


class KeypointDecoder(nn.Module):
    """Keypoints (B, K, 2) -> an image (B, 3, h, w): each keypoint drawn as a Gaussian blob
    on its own channel, then a few convolutions and a learnt background. The image can be
    rebuilt only from where the keypoints are, so whatever moves in the frames must be
    followed by one (the bottleneck of Jakab et al., 2018, without their appearance branch)."""

    def __init__(self, keypoints: int, h: int, w: int, width: int = 32):
        super().__init__()
        self.register_buffer("grid", pixel_grid(h, w))
        self.net = nn.Sequential(nn.Conv2d(keypoints, width, 3, padding=1), nn.ReLU(),
                                 nn.Conv2d(width, width, 3, padding=1), nn.ReLU(), nn.Conv2d(width, 3, 3, padding=1))
        self.background = nn.Parameter(torch.full((1, 3, h, w), 0.5))

    def forward(self, kp: torch.Tensor) -> torch.Tensor:
        d2 = ((self.grid[None, None] - kp[:, :, None, None, :]) ** 2).sum(-1)  # (B, K, h, w)
        return self.background + self.net(torch.exp(-d2 / (2 * AE_BLOB_SIGMA ** 2)))


def _spatial_softmax(net: nn.Module) -> nn.Module:
    if getattr(net, "pool", None) is None:
        raise ValueError("the autoencoder target and --whiten-projection need vision.pool='spatial_softmax' (they read the keypoints)")
    return net.pool


def _keypoints(net: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """The resnet's spatial-softmax keypoints (B, K, 2) of crops in [0, 255], before its projection."""
    z = _spatial_softmax(net)(net.stages(net.stem((x / 255.0 - net.mean) / net.std)))
    return z.view(len(z), -1, 2)


def _autoencoder_steps(model: "Readout", images: np.ndarray, rows: np.ndarray, steps: int, batch: int, lr: float,
                       rng: np.random.Generator, progress: bool, decoder_width: int = 32,
                       downsample: int = AE_DOWNSAMPLE, motion: Optional[np.ndarray] = None,
                       motion_weight: float = MOTION_WEIGHT) -> None:
    """Label-free: the resnet's keypoints decoded (KeypointDecoder) into the same random crop
    at 1/downsample of its size, per-pixel MSE on images in [0, 1]. With `motion` (N, D), the
    demonstrations' own coming wrist motion standardised, the model's head regresses it from
    the same keypoints through the resnet's projection as well, so the keypoints follow what
    moves in the image and what the motion depends on."""
    if downsample < 1:
        raise ValueError(f"the autoencoder's downsampling must be a whole factor of at least 1, got {downsample}")
    crop, net = model.vision[0].train(), model.vision[-1]
    h, w = crop.h // downsample, crop.w // downsample
    decoder = KeypointDecoder(_spatial_softmax(net).conv.out_channels, h, w, decoder_width)
    opt = torch.optim.Adam(list(net.parameters()) + list(decoder.parameters()), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    t0 = time.time()
    if motion is not None:
        opt.add_param_group({"params": list(model.head.parameters())})
    for step in range(steps):
        b = rng.choice(rows, batch)
        x = crop(_images(images, b))
        goal = nn.functional.interpolate(x / 255.0, size=(h, w), mode="area")
        kp = _keypoints(net, x)
        loss = ((decoder(kp) - goal) ** 2).mean()
        if motion is not None:
            loss = loss + motion_weight * ((model.head(net.proj(kp.flatten(1))) - torch.from_numpy(motion[b])) ** 2).mean()
        _step_done(opt, loss, "autoencoder", step, steps, t0, progress)
        sched.step()


#: whitening adds this fraction of the mean keypoint variance to every component's, so that
#: directions which barely move in the demonstrations are not blown up to unit variance
WHITEN_SHRINK = 0.05


def whiten_keypoint_projection(vision: nn.Module, images: np.ndarray, rows: np.ndarray) -> None:
    """Set the resnet's projection (keypoints -> features) to the keypoints' shrunk PCA
    whitening on the frames `rows` (eval mode: centre crop), its other outputs zero. An encoder
    trained without a head (autoencoder) leaves its projection random, and a policy reading it
    frozen would see a keypoint that moves a pixel as a change of a few thousandths."""
    crop, net = vision[0], vision[-1]
    was_training = vision.training
    vision.eval()
    with torch.no_grad():
        kp = torch.cat([_keypoints(net, crop(_images(images, rows[i:i + 256]))).flatten(1)
                        for i in range(0, len(rows), 256)]).numpy()
        mu = kp.mean(0)
        k = min(kp.shape[1], net.proj.out_features)  # the tactile features' whitening, here on unit-std keypoints
        w = whitening_basis(kp, mu, np.ones_like(mu), k, WHITEN_SHRINK).T  # (k, 2K), the strongest first
        net.proj.weight.zero_()
        net.proj.bias.zero_()
        net.proj.weight[:k] = w
        net.proj.bias[:k] = -(w @ torch.from_numpy(mu))
    vision.train(was_training)


def _ridge_fit_predict(x_tr: np.ndarray, y_tr: np.ndarray, x_te: np.ndarray, l2: float = 1e-2) -> np.ndarray:
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-6
    a, b = (x_tr - mu) / sd, (x_te - mu) / sd
    w = np.linalg.solve(a.T @ a / len(a) + l2 * np.eye(a.shape[1]), a.T @ (y_tr - y_tr.mean(0)) / len(a))
    return b @ w + y_tr.mean(0)


def _features(vision: nn.Module, images: np.ndarray, rows: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return np.concatenate([vision(_images(images, rows[i:i + 256])).numpy() for i in range(0, len(rows), 256)]).astype(np.float64)


def run(data: str, task: str, train_steps: int = 2000, batch: int = 64, lr: float = 1e-3, held_out: float = 0.2,
        vision_cfg: VisionConfig = CPU_VISION, seed: int = 0, threads: int = 1, progress: bool = True,
        save_encoder: Optional[str] = None, target: str = "privileged", probe_frames: int = 20000,
        whiten_projection: bool = False, ae_downsample: int = AE_DOWNSAMPLE) -> dict:
    """Train the encoder on `target` (one of TARGETS, described in the module docstring), then
    read the task's state and decision from its frozen features by a ridge regression fitted on the
    training episodes' frames and scored on the held-out episodes'."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    buf = open_data(data, progress=False)
    ends = np.asarray(buf.episode_ends)
    images = np.asarray(buf["image"])  # (N, H, W, 3) uint8
    priv = np.asarray(buf["privileged"], dtype=np.float64)
    decision = DECISIONS.get(task)
    y_state = targets(priv, decision)
    with_motion = target in ("future-motion", "autoencoder+motion")
    y = future_motion(np.asarray(buf["arm_pose"], dtype=np.float64), ends) if with_motion else y_state
    train_mask, test_mask = split_episodes(len(ends), held_out, seed=seed)
    train_eps, test_eps = np.flatnonzero(train_mask), np.flatnonzero(test_mask)
    tr, _ = _rows(ends, train_eps)
    te, te_step = _rows(ends, test_eps)
    mu, sd = y[tr].mean(0), y[tr].std(0) + 1e-6
    yn = ((y - mu) / sd).astype(np.float32)
    model = Readout(replace(vision_cfg, image_size=tuple(images.shape[1:3])), y.shape[1])
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, train_steps)
    rng = np.random.default_rng(seed)
    t0 = time.time()
    model.train()
    if target == "byol":
        _byol_steps(model, images, tr, train_steps, batch, lr, rng, progress)
    elif target.startswith("autoencoder"):
        _autoencoder_steps(model, images, tr, train_steps, batch, lr, rng, progress, downsample=ae_downsample,
                           motion=yn if with_motion else None)
    trained_above = target in ("byol", "autoencoder", "autoencoder+motion")
    for step in range(0 if trained_above else train_steps):
        b = rng.choice(tr, batch)
        _step_done(opt, ((model(_images(images, b)) - torch.from_numpy(yn[b])) ** 2).mean(), target, step, train_steps, t0,
                   progress)
        sched.step()
    if progress:
        print()
    model.eval()
    if whiten_projection:
        whiten_keypoint_projection(model.vision, images, rng.choice(tr, min(probe_frames, len(tr)), replace=False))
    if save_encoder:
        torch.save(model.vision[-1].state_dict(), save_encoder)
    fit_rows = rng.choice(tr, min(probe_frames, len(tr)), replace=False)
    f_fit, f_te = _features(model.vision, images, fit_rows), _features(model.vision, images, te)
    pred = _ridge_fit_predict(f_fit, y_state[fit_rows], f_te)
    truth = y_state[te]
    names = list(task_class(task).privileged_names)
    names = names if len(names) == priv.shape[1] else [f"privileged[{i}]" for i in range(priv.shape[1])]
    r2 = 1 - ((pred - truth) ** 2).mean(0) / (truth.var(0) + 1e-12)
    out = {"data": data, "task": task, "target": target, "train_episodes": len(train_eps), "test_episodes": len(test_eps),
           "train_steps": train_steps, "seconds": round(time.time() - t0, 1),
           **({"ae_downsample": ae_downsample} if target.startswith("autoencoder") else {}),
           "r2": {n: round(float(v), 3) for n, v in zip(names, r2[:priv.shape[1]])}}
    if with_motion:
        with torch.no_grad():
            own = np.concatenate([model(_images(images, te[i:i + 256])).numpy() for i in range(0, len(te), 256)]) * sd + mu
        out["target_r2"] = round(float(np.mean(1 - ((own - y[te]) ** 2).mean(0) / (y[te].var(0) + 1e-12))), 3)
    if decision is not None:
        a_true = decision.angle(priv[te])
        a_pred = np.arctan2(pred[:, -1], pred[:, -2])
        err = np.abs(_wrap_deg(a_pred - a_true))
        first = te_step < FIRST_FRAMES
        d = {"median_error_deg": round(float(np.median(err)), 1),
             "median_error_deg_first_frames": round(float(np.median(err[first])), 1)}
        if decision.signed:
            # only where a turn is left to do: near zero the sign is noise, not a decision
            left = np.abs(a_true) > np.deg2rad(TURN_LEFT_DEG)
            right = np.sign(a_pred) == np.sign(a_true)
            d[f"sign_accuracy_turn_over_{TURN_LEFT_DEG:g}_deg"] = round(float(right[left].mean()), 3)
            d["sign_accuracy_first_frames"] = round(float(right[first & left].mean()), 3)
        out["decision"] = {"name": decision.name, **d}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a task's demonstrations (zarr or MCAP directory)")
    ap.add_argument("--task", required=True, help="the task's name (picks the decision variable: reorient, flip)")
    ap.add_argument("--steps", type=int, default=2000, help="training steps")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--held-out-fraction", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="vision.KEY=VALUE",
                    help="override the CPU preset's camera encoder, e.g. vision.keypoints=64")
    ap.add_argument("--target", choices=TARGETS, default="privileged",
                    help="what the encoder is trained on: the simulator's state (privileged), the demonstrations' "
                         "coming wrist motion (future-motion), nothing but the frames (byol, autoencoder) or the "
                         "autoencoder beside the coming motion (autoencoder+motion); the state is read out "
                         "linearly in every case")
    ap.add_argument("--whiten-projection", action="store_true",
                    help="before saving, set the projection (keypoints -> features) to the keypoints' shrunk whitening")
    ap.add_argument("--ae-downsample", type=int, default=AE_DOWNSAMPLE,
                    help="the autoencoder rebuilds the crop at 1/N of its size on each side (1: full size)")
    ap.add_argument("--out", help="write the result as JSON here too")
    ap.add_argument("--save-encoder", metavar="PATH", help="save the trained resnet's state dict here (for vision.resnet_weights)")
    args = ap.parse_args(argv)
    try:
        cfg = config_overrides.apply_overrides(CPU_VISION, args.set, root="vision")
    except ValueError as err:
        raise SystemExit(f"--set: {err}") from None
    res = run(args.data, args.task, args.steps, args.batch, args.lr, args.held_out_fraction, cfg, args.seed, args.threads,
              save_encoder=args.save_encoder, target=args.target, whiten_projection=args.whiten_projection,
              ae_downsample=args.ae_downsample)
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
