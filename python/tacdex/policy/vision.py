"""Vision backbones for the policy: a small ResNet with GroupNorm trained from scratch (the
default), or DINOv2 through transformers' `Dinov2Model` from a local weights directory.

Images enter as uint8 or float (B, 3, H, W) in [0, 255]; the crop is random in training and
central at inference (diffusion_policy's augmentation)."""
from __future__ import annotations

import os
from typing import Sequence

import torch
from torch import nn
import torch.nn.functional as F


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, c // 16), c)


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.n1 = _gn(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.n2 = _gn(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _gn(c_out))

    def forward(self, x):
        h = F.relu(self.n1(self.conv1(x)))
        h = self.n2(self.conv2(h))
        return F.relu(h + (x if self.down is None else self.down(x)))


def pixel_grid(h: int, w: int, device=None, dtype=None) -> torch.Tensor:
    """(h, w, 2): each pixel's (x, y) in [-1, 1], the coordinates spatial-softmax keypoints are in."""
    ys = torch.linspace(-1.0, 1.0, h, device=device, dtype=dtype)
    xs = torch.linspace(-1.0, 1.0, w, device=device, dtype=dtype)
    return torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1)


class SpatialSoftmax(nn.Module):
    """Feature map (B, C, H, W) -> keypoints (B, 2K): a 1x1 convolution to K maps, a softmax
    over each map's pixels, and the expected (x, y) in [-1, 1] under it. The output is where
    things are in the image, which is what a policy needs from its camera and what global
    average pooling throws away (it must then be relearned from padding effects)."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, keypoints, 1)
        self.out_dim = 2 * keypoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, _, H, W = x.shape
        logits = self.conv(x).flatten(2)  # (B, K, H*W)
        attn = torch.softmax(logits, dim=-1)
        grid = pixel_grid(H, W, x.device, attn.dtype).reshape(H * W, 2)
        return (attn @ grid).flatten(1)  # (B, K*2)


class SmallResNet(nn.Module):
    """ResNet-18-like layout (stem, stages of basic blocks, then global average pooling or
    spatial-softmax keypoints) at reduced widths, GroupNorm instead of BatchNorm (batch
    statistics and EMA do not mix), then a linear projection to `feature_dim`."""

    def __init__(self, widths: Sequence[int] = (32, 64, 128, 256), blocks_per_stage: int = 1, feature_dim: int = 128,
                 pool: str = "avg", keypoints: int = 32):
        super().__init__()
        w0 = widths[0]
        self.stem = nn.Sequential(nn.Conv2d(3, w0, 5, 2, 2, bias=False), _gn(w0), nn.ReLU())
        stages = []
        c = w0
        for i, w in enumerate(widths):
            for j in range(blocks_per_stage):
                stages.append(BasicBlock(c, w, 2 if (j == 0 and i > 0) else 1))
                c = w
        self.stages = nn.Sequential(*stages)
        if pool == "avg":
            self.pool: nn.Module | None = None
            pooled = c
        elif pool == "spatial_softmax":
            self.pool = SpatialSoftmax(c, keypoints)
            pooled = self.pool.out_dim
        else:
            raise ValueError(f"unknown vision pool {pool!r} (avg, spatial_softmax)")
        self.proj = nn.Linear(pooled, feature_dim)
        self.out_dim = feature_dim
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        x = (img.float() / 255.0 - self.mean) / self.std
        x = self.stages(self.stem(x))
        return self.proj(x.mean(dim=(2, 3)) if self.pool is None else self.pool(x))


class Dinov2Backbone(nn.Module):
    """transformers' Dinov2Model loaded from a local directory (no hub access); the CLS token
    (pooler output) projected to `feature_dim`. Frozen unless `finetune`."""

    def __init__(self, path: str | None, feature_dim: int = 128, finetune: bool = False):
        super().__init__()
        if not path:
            raise ValueError(
                "vision.backbone='dinov2' needs vision.dinov2_path: a local directory holding a "
                "transformers Dinov2Model (config.json + weights), e.g. saved with save_pretrained()"
            )
        if not os.path.isdir(path) or not os.path.isfile(os.path.join(path, "config.json")):
            raise FileNotFoundError(
                f"vision.dinov2_path={path!r} is not a directory with a config.json: download DINOv2 "
                "weights once (e.g. facebook/dinov2-small) and point vision.dinov2_path at that directory"
            )
        try:
            from transformers import Dinov2Model
        except ImportError as err:  # pragma: no cover - depends on the environment
            raise ImportError("vision.backbone='dinov2' needs the `transformers` package (see requirements.txt)") from err
        self.model = Dinov2Model.from_pretrained(path, local_files_only=True)
        self.finetune = finetune
        if not finetune:
            for p in self.model.parameters():
                p.requires_grad_(False)
            self.model.eval()
        self.proj = nn.Linear(self.model.config.hidden_size, feature_dim)
        self.out_dim = feature_dim
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    def train(self, mode: bool = True):
        super().train(mode)
        if not self.finetune:
            self.model.eval()
        return self

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        x = (img.float() / 255.0 - self.mean) / self.std
        patch = self.model.config.patch_size
        H, W = x.shape[-2:]
        if H % patch or W % patch:  # DINOv2 needs multiples of the patch size
            x = F.interpolate(x, size=(max(patch, H // patch * patch), max(patch, W // patch * patch)), mode="bilinear", align_corners=False)
        with torch.set_grad_enabled(self.finetune and torch.is_grad_enabled()):
            out = self.model(pixel_values=x).pooler_output
        return self.proj(out)


class Crop(nn.Module):
    """Random crop (one offset per image) in training mode, centre crop in eval mode."""

    def __init__(self, size: Sequence[int], random: bool = True):
        super().__init__()
        self.h, self.w = int(size[0]), int(size[1])
        self.random = random

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        H, W = img.shape[-2:]
        if (H, W) == (self.h, self.w):
            return img
        if H < self.h or W < self.w:
            raise ValueError(f"image {H}x{W} is smaller than the crop {self.h}x{self.w}")
        if self.training and self.random:
            B = img.shape[0]
            ys = torch.randint(0, H - self.h + 1, (B,), device=img.device)
            xs = torch.randint(0, W - self.w + 1, (B,), device=img.device)
            iy = ys[:, None] + torch.arange(self.h, device=img.device)[None]  # (B, h)
            ix = xs[:, None] + torch.arange(self.w, device=img.device)[None]  # (B, w)
            b = torch.arange(B, device=img.device)[:, None, None]
            # gather (B, C, h, w)
            out = img.permute(0, 2, 3, 1)[b, iy[:, :, None], ix[:, None, :]]
            return out.permute(0, 3, 1, 2)
        y0, x0 = (H - self.h) // 2, (W - self.w) // 2
        return img[..., y0 : y0 + self.h, x0 : x0 + self.w]


class Resize(nn.Module):
    """Area-average resize of (B, 3, H, W) images in [0, 255] to `size` (kept as float)."""

    def __init__(self, size: Sequence[int]):
        super().__init__()
        self.size = (int(size[0]), int(size[1]))

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        if tuple(img.shape[-2:]) == self.size:
            return img
        return F.interpolate(img.float(), size=self.size, mode="area")


def load_resnet_weights(vision: nn.Module, path: str) -> None:
    """Start `build_vision`'s resnet from a saved state dict (a clear error if it does not fit)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"vision.resnet_weights={path!r} is not a file (a torch state dict of the resnet backbone)")
    net = vision[-1]
    if not isinstance(net, SmallResNet):
        raise ValueError("vision.resnet_weights applies to vision.backbone='resnet' only")
    state = torch.load(path, map_location="cpu", weights_only=True)
    try:
        net.load_state_dict(state)
    except RuntimeError as err:
        raise ValueError(f"vision.resnet_weights={path!r} does not fit this vision config (widths, pool, keypoints, "
                         f"feature_dim): {str(err).splitlines()[0]}") from err


def build_vision(cfg) -> nn.Module | None:
    """(B, 3, H, W) images -> (B, feature_dim), crop included; None for backbone 'none'."""
    if cfg.backbone == "none":
        return None
    if cfg.backbone == "resnet":
        net = SmallResNet(cfg.widths, cfg.blocks_per_stage, cfg.feature_dim, cfg.pool, cfg.keypoints)
    elif cfg.backbone == "dinov2":
        net = Dinov2Backbone(cfg.dinov2_path, cfg.feature_dim, cfg.dinov2_finetune)
    else:
        raise ValueError(f"unknown vision backbone {cfg.backbone!r} (resnet, dinov2, none)")
    stages = [Crop(cfg.crop_size, cfg.random_crop)]
    if cfg.resize is not None:
        stages.append(Resize(cfg.resize))
    m = nn.Sequential(*stages, net)
    m.out_dim = net.out_dim
    return m
