"""BYOL pretraining of the T-DEX tactile-image encoder.

Augmentations as T-DEX publishes them for tactile images: with probability 0.5 a random
resized crop (scale 0.9-1, aspect 3/4-4/3, resized back to the image size), with
probability 0.5 a 3 x 3 Gaussian blur (sigma uniform in [1, 2]), then normalisation by the
training images' per-channel mean and std. BYOL: an online network (encoder, projector,
predictor) regresses an exponential-moving-average target network's projection of the
other view; loss 2 - 2 cos, symmetrised. Images come from ``hand.tactile_image`` on the
cached raw forces. ImageNet-style initial weights only from a local path
(``TDexEncoder(weights_path=...)``); nothing is downloaded.
"""
from __future__ import annotations

import copy
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .. import runstate, runtime
from ..models import ENCODER_DIR, save_encoder
from ..models.encoders import TDexEncoder
from ..runstate import atomic_write_json
from .data import PlayCache, batch_indices, steps_per_epoch

BYOL_FORMAT = "tacdex-byol-v1"
# what a resumed run may change (see `tacdex.runstate`): how it runs and reports only
BYOL_RESUME_IGNORED = ("progress", "eval_every", "log_every", "device")


@dataclass
class BYOLConfig:
    steps: int = 2000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    tau: float = 0.99               # EMA rate of the target network
    proj_hidden: int = 1024
    proj_dim: int = 256
    crop_p: float = 0.5
    crop_scale: tuple = (0.9, 1.0)
    blur_p: float = 0.5
    blur_sigma: tuple = (1.0, 2.0)
    out_dim: int = 128
    weights_path: Optional[str] = None
    val_fraction: float = 0.1
    split_seed: int = 0
    seed: int = 0
    eval_every: int = 200
    log_every: int = 20
    progress: bool = True
    device: str = "auto"  # as the force pretraining's run.device


def random_resized_crop(x: torch.Tensor, p: float, scale=(0.9, 1.0), ratio=(3 / 4, 4 / 3),
                        generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """Per image, with probability p: crop a random box of area fraction in ``scale`` and
    aspect in ``ratio`` and resize it back to (H, W) (bilinear)."""
    B = x.shape[0]
    apply = torch.rand(B, generator=generator) < p
    area = torch.empty(B).uniform_(*scale, generator=generator)
    logr = torch.empty(B).uniform_(math.log(ratio[0]), math.log(ratio[1]), generator=generator)
    r = logr.exp()
    w = (area * r).sqrt().clamp(max=1.0)
    h = (area / r).sqrt().clamp(max=1.0)
    cx = (torch.rand(B, generator=generator) * 2 - 1) * (1 - w)
    cy = (torch.rand(B, generator=generator) * 2 - 1) * (1 - h)
    w, h = torch.where(apply, w, 1.0), torch.where(apply, h, 1.0)
    cx, cy = torch.where(apply, cx, 0.0), torch.where(apply, cy, 0.0)
    theta = torch.zeros(B, 2, 3)
    theta[:, 0, 0], theta[:, 0, 2], theta[:, 1, 1], theta[:, 1, 2] = w, cx, h, cy
    grid = F.affine_grid(theta.to(device=x.device, dtype=x.dtype), list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


def gaussian_blur3(x: torch.Tensor, p: float, sigma=(1.0, 2.0), generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """Per image, with probability p: a 3 x 3 Gaussian blur with sigma uniform in ``sigma``
    (reflect padding)."""
    B, C = x.shape[:2]
    apply = torch.rand(B, generator=generator) < p
    s = torch.empty(B).uniform_(*sigma, generator=generator)
    k1 = torch.exp(-torch.tensor([1.0, 0.0, 1.0]).unsqueeze(0) / (2 * s.unsqueeze(1) ** 2))  # (B, 3)
    k1 = k1 / k1.sum(1, keepdim=True)
    k = (k1.unsqueeze(2) * k1.unsqueeze(1))  # (B, 3, 3)
    ident = torch.zeros(3, 3)
    ident[1, 1] = 1
    k = torch.where(apply.view(B, 1, 1), k, ident).to(device=x.device, dtype=x.dtype)
    xp = F.pad(x.reshape(1, B * C, *x.shape[2:]), (1, 1, 1, 1), mode="reflect")
    out = F.conv2d(xp, k.repeat_interleave(C, 0).unsqueeze(1), groups=B * C)
    return out.view_as(x)


def mlp(i: int, h: int, o: int) -> nn.Module:
    return nn.Sequential(nn.Linear(i, h), nn.BatchNorm1d(h), nn.ReLU(inplace=True), nn.Linear(h, o))


class BYOL(nn.Module):
    def __init__(self, encoder: TDexEncoder, cfg: BYOLConfig):
        super().__init__()
        self.cfg = cfg
        self.online = encoder
        self.projector = mlp(encoder.out_dim, cfg.proj_hidden, cfg.proj_dim)
        self.predictor = mlp(cfg.proj_dim, cfg.proj_hidden, cfg.proj_dim)
        self.target = copy.deepcopy(nn.ModuleDict({"enc": encoder, "proj": self.projector}))
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.register_buffer("mean", torch.zeros(3))
        self.register_buffer("std", torch.ones(3))

    def augment(self, img: torch.Tensor, g: Optional[torch.Generator]) -> torch.Tensor:
        c = self.cfg
        x = random_resized_crop(img, c.crop_p, tuple(c.crop_scale), generator=g)
        x = gaussian_blur3(x, c.blur_p, tuple(c.blur_sigma), generator=g)
        return (x - self.mean.view(1, -1, 1, 1)) / self.std.view(1, -1, 1, 1)

    def loss(self, img: torch.Tensor, g: Optional[torch.Generator] = None) -> torch.Tensor:
        v1, v2 = self.augment(img, g), self.augment(img, g)
        both = torch.cat([v1, v2])
        p = self.predictor(self.projector(self.online({"tactile_image": both})))
        with torch.no_grad():
            t = self.target["proj"](self.target["enc"]({"tactile_image": both}))
        p1, p2 = p.chunk(2)
        t1, t2 = t.chunk(2)

        def reg(a, b):
            return 2 - 2 * F.cosine_similarity(a, b.detach(), dim=-1)

        return (reg(p1, t2) + reg(p2, t1)).mean()

    @torch.no_grad()
    def update_target(self) -> None:
        tau = self.cfg.tau
        online = list(self.online.parameters()) + list(self.projector.parameters())
        target = list(self.target["enc"].parameters()) + list(self.target["proj"].parameters())
        for o, t in zip(online, target):
            t.mul_(tau).add_(o.detach(), alpha=1 - tau)
        for o, t in zip(list(self.online.buffers()) + list(self.projector.buffers()),
                        list(self.target["enc"].buffers()) + list(self.target["proj"].buffers())):
            t.copy_(o)


def _images(cache: PlayCache, hand, idx: np.ndarray) -> torch.Tensor:
    raw = np.asarray(cache.array("raw_force")[idx]).astype(np.float64)
    return torch.from_numpy(np.ascontiguousarray(hand.tactile_image(raw), dtype=np.float32))


def pretrain_byol(cfg: BYOLConfig, cache: PlayCache, out_dir: str | os.PathLike, hand,
                  resume: Optional[bool] = None) -> dict:
    """BYOL pretraining into `out_dir`; `resume` as in `tacdex.runstate` (None: continue a run
    with the same settings if the directory holds one)."""
    for name in ("eval_every", "log_every"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be >= 1 (a step count), got {getattr(cfg, name)}")
    from tqdm import tqdm

    from .train import plot_curves, save_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    last = out / "last.pt"
    ck = runstate.find_run(out, last.name, resume, fmt=BYOL_FORMAT)
    inputs = {"frames": len(cache), "episodes": cache.num_episodes}
    if ck is not None:
        runstate.check_settings(ck, last, {**asdict(BYOLConfig()), **(ck.get("config") or {})}, asdict(cfg),
                                BYOL_RESUME_IGNORED, inputs)
    torch.manual_seed(cfg.seed)
    device = runtime.resolve_device(cfg.device)
    split = cache.split(cfg.val_fraction, cfg.split_seed)
    enc = TDexEncoder(out_dim=cfg.out_dim, weights_path=cfg.weights_path)
    model = BYOL(enc, cfg)
    sample = split.train_frames[:: max(1, len(split.train_frames) // 5000)]
    imgs = _images(cache, hand, sample)
    model.mean.copy_(imgs.mean((0, 2, 3)))
    model.std.copy_(imgs.std((0, 2, 3)).clamp_min(1e-6))
    model.to(device)
    params = list(model.online.parameters()) + list(model.projector.parameters()) + list(model.predictor.parameters())
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    state = {"step": 0, "history": {"train": [], "eval": []}, "best": None}
    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        gen.set_state(ck["rng"])
        state = {"step": ck["step"], "history": ck["history"], "best": ck.get("best")}
        runstate.announce_resume(ck, cfg.steps)
        del ck
    atomic_write_json(asdict(cfg), out / "config.json")
    spe = steps_per_epoch(len(split.train_frames), cfg.batch_size)
    val = split.val_frames if len(split.val_frames) else split.train_frames

    def evaluate() -> float:
        model.eval()
        g = torch.Generator().manual_seed(cfg.seed + 1)
        tot, n = 0.0, 0
        with torch.no_grad():
            for s in range(0, min(len(val), 4 * cfg.batch_size), cfg.batch_size):
                img = runtime.to_device(_images(cache, hand, val[s:s + cfg.batch_size]), device)
                if img.shape[0] < 2:
                    continue
                tot += float(model.loss(img, g)) * img.shape[0]
                n += img.shape[0]
        model.train()
        return tot / max(n, 1)

    def ckpt() -> dict:
        return {"format": BYOL_FORMAT, "step": state["step"], "config": asdict(cfg), "model": model.state_dict(),
                "optimizer": opt.state_dict(), "rng": gen.get_state(), "history": state["history"],
                "best": state["best"], "encoder": model.online.state_dict(), "inputs": inputs}

    bar = tqdm(total=cfg.steps, initial=state["step"], desc="byol", unit="step", disable=not cfg.progress)
    cost = runtime.CostProbe("byol", cfg.steps, state["step"], cfg.progress)
    model.train()
    while state["step"] < cfg.steps:
        epoch, pos = divmod(state["step"], spe)
        for idx in list(batch_indices(split.train_frames, cfg.batch_size, epoch, cfg.seed))[pos:]:
            if state["step"] >= cfg.steps:
                break
            img = runtime.to_device(_images(cache, hand, idx), device)
            loss = model.loss(img, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            model.update_target()
            state["step"] += 1
            bar.update(1)
            cost.step(state["step"])
            s = state["step"]
            if s % cfg.log_every == 0 or s == cfg.steps:
                state["history"]["train"].append({"step": s, "loss": float(loss.detach())})
                bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
            if s % cfg.eval_every == 0 or s == cfg.steps:
                v = evaluate()
                state["history"]["eval"].append({"step": s, "val_byol_loss": v})
                if state["best"] is None or v < state["best"]["val_byol_loss"]:
                    state["best"] = {"step": s, "val_byol_loss": v}
                    save_atomic(ckpt(), out / "best.pt")
                    save_encoder(model.online, out / ENCODER_DIR, None, s, asdict(cfg))
                save_atomic(ckpt(), last)
                plot_curves({"train": state["history"]["train"], "eval": []}, out / "loss_curve.png")
                atomic_write_json({"step": s, "best": state["best"], "history": state["history"], "config": asdict(cfg)},
                                  out / "metrics.json")
    bar.close()
    return {"step": state["step"], "best": state["best"], "history": state["history"]}
