"""A 1-D temporal U-Net over action sequences, conditioned by FiLM on the diffusion step and
the observation features (the ConditionalUnet1D architecture of Chi et al., 2023: residual
Conv1d-GroupNorm-Mish blocks, a per-channel scale and bias predicted from the condition,
stride-2 down-sampling, transposed-conv up-sampling with skip connections)."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from torch import nn


class StepEmbedding(nn.Module):
    """Sinusoidal embedding of the (integer) diffusion step, then a 2-layer MLP."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2:
            raise ValueError(f"diffusion_step_embed_dim must be even, got {dim}")
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / (half - 1))
        ang = t.float()[:, None] * freqs[None, :]
        return self.mlp(torch.cat([ang.sin(), ang.cos()], dim=-1))


class ConvNormAct(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int):
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
            nn.GroupNorm(groups, c_out),
            nn.Mish(),
        )


class FiLMResBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int, predict_scale: bool):
        super().__init__()
        self.conv1 = ConvNormAct(c_in, c_out, kernel, groups)
        self.conv2 = ConvNormAct(c_out, c_out, kernel, groups)
        self.predict_scale = predict_scale
        self.c_out = c_out
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, c_out * 2 if predict_scale else c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def obs_film(self, obs_cond: torch.Tensor, step_dim: int) -> torch.Tensor:
        """The observation part of the FiLM linear, W_obs mish(obs) + b: constant over the
        denoising steps of one sample, so `sample` computes it once (mish is elementwise, so
        Linear(mish([step, obs])) = W_step mish(step) + W_obs mish(obs) + b)."""
        lin = self.film[1]
        return nn.functional.linear(nn.functional.mish(obs_cond), lin.weight[:, step_dim:], lin.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, obs_film: Optional[torch.Tensor] = None) -> torch.Tensor:
        h = self.conv1(x)
        if obs_film is None:
            f = self.film(cond)
        else:  # cond is the step embedding only
            lin = self.film[1]
            f = obs_film + nn.functional.linear(nn.functional.mish(cond), lin.weight[:, : cond.shape[-1]])
        f = f.unsqueeze(-1)
        if self.predict_scale:
            scale, bias = f[:, : self.c_out], f[:, self.c_out :]
            h = h * scale + bias
        else:
            h = h + f
        h = self.conv2(h)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """eps_theta(a_t, t, obs): input (B, T, action_dim), returns (B, T, action_dim)."""

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: Sequence[int] = (64, 128, 256),
        kernel_size: int = 5,
        n_groups: int = 8,
        diffusion_step_embed_dim: int = 128,
        cond_predict_scale: bool = True,
    ):
        super().__init__()
        dims = [action_dim, *down_dims]
        self.step_emb = StepEmbedding(diffusion_step_embed_dim)
        cond_dim = diffusion_step_embed_dim + global_cond_dim
        block = lambda ci, co: FiLMResBlock(ci, co, cond_dim, kernel_size, n_groups, cond_predict_scale)  # noqa: E731

        self.down = nn.ModuleList()
        n = len(down_dims)
        for i, (ci, co) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == n - 1
            self.down.append(nn.ModuleList([
                block(ci, co), block(co, co),
                nn.Conv1d(co, co, 3, stride=2, padding=1) if not last else nn.Identity(),
            ]))
        mid = dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        rev = list(zip(dims[1:-1], dims[2:]))[::-1]  # (lower width, higher width), deepest first
        for ci, co in rev:
            self.up.append(nn.ModuleList([
                block(co * 2, ci), block(ci, ci),
                nn.ConvTranspose1d(ci, ci, 4, stride=2, padding=1),
            ]))
        self.final = nn.Sequential(ConvNormAct(dims[1], dims[1], kernel_size, n_groups), nn.Conv1d(dims[1], action_dim, 1))

    def blocks(self) -> list:
        return [b for level in self.down for b in level[:2]] + list(self.mid) + [b for level in self.up for b in level[:2]]

    def prepare_cond(self, global_cond: torch.Tensor) -> dict:
        """Per-block observation FiLM terms for repeated calls with the same condition."""
        dim = self.step_emb.dim
        return {id(b): b.obs_film(global_cond, dim) for b in self.blocks()}

    def forward(self, sample: torch.Tensor, timestep, global_cond: Optional[torch.Tensor] = None,
                cond_cache: Optional[dict] = None) -> torch.Tensor:
        """`cond_cache` (from `prepare_cond(global_cond)`) replaces `global_cond`: same result,
        the observation part of every FiLM layer computed once per sample instead of per step."""
        x = sample.transpose(1, 2)  # (B, D, T)
        B = x.shape[0]
        t = torch.as_tensor(timestep, device=x.device)
        if t.ndim == 0:
            t = t.expand(B)
        cond = self.step_emb(t)
        if cond_cache is None and global_cond is not None:
            cond = torch.cat([cond, global_cond], dim=-1)
        cc = cond_cache or {}
        run = lambda b, h: b(h, cond, cc.get(id(b)))  # noqa: E731
        skips = []
        for b1, b2, down in self.down:
            x = run(b2, run(b1, x))
            skips.append(x)
            x = down(x)
        for b in self.mid:
            x = run(b, x)
        for b1, b2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(run(b2, run(b1, x)))
        x = self.final(x)
        return x.transpose(1, 2)
