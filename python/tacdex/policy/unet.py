"""A 1-D temporal U-Net over action sequences, conditioned by FiLM on the diffusion step and
the observation features (the ConditionalUnet1D architecture of Chi et al., 2023: residual
Conv1d-GroupNorm-Mish blocks, a per-channel scale and bias predicted from the condition,
stride-2 down-sampling, transposed-conv up-sampling with skip connections)."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from torch import nn


# sequences at most this long go through `conv1d_tm` (time-major im2col + one matrix product)
# at inference, longer ones through F.conv1d. At batch 1 on the 2-core CPU, with the traced
# sampler, im2col beat F.conv1d at length 16 too (37.0 vs 43.0 ms a sample, interleaved)
TIME_MAJOR_MAX_LEN = 16


def _cached_weight(conv: nn.Module, make) -> torch.Tensor:
    """``make(conv.weight)`` cached on the module while the weight is the same tensor at the
    same version (an in-place update or a new parameter recomputes it)."""
    w = conv.weight
    c = conv.__dict__.get("_tm_weight")
    if c is None or c[0] is not w or c[1] != w._version or c[2].device != w.device or c[2].dtype != w.dtype:
        conv.__dict__["_tm_weight"] = c = (w, w._version, make(w.detach()).contiguous())
    return c[2]


def _time_major_weight(conv: nn.Conv1d) -> torch.Tensor:
    """conv.weight (C_out, C_in, k) as (C_out, k * C_in)."""
    return _cached_weight(conv, lambda w: w.permute(0, 2, 1).reshape(w.shape[0], -1))


def _polyphase_weight(up: nn.ConvTranspose1d) -> torch.Tensor:
    """A ConvTranspose1d(k=4, stride=2, padding=1) weight (C_in, C_out, 4) as one (2 C_out,
    3 C_in) matrix over the windows [x[m-1], x[m], x[m+1]]: output 2m is W3' x[m-1] + W1' x[m],
    output 2m+1 is W2' x[m] + W0' x[m+1], with W_k' = weight[:, :, k] transposed."""
    def make(w):
        z = torch.zeros_like(w[:, :, 0].t())
        even = torch.cat([w[:, :, 3].t(), w[:, :, 1].t(), z], 1)
        odd = torch.cat([z, w[:, :, 2].t(), w[:, :, 0].t()], 1)
        return torch.cat([even, odd], 0)
    return _cached_weight(up, make)


def _windows(x: torch.Tensor, k: int, p: int, stride: int = 1) -> torch.Tensor:
    """x (B, C, L) zero-padded by p as windows (B, L_out, k * C), window position then channel:
    views and one copy. No arithmetic on x's shape, which a TorchScript trace would record as
    tensor operations run on every call."""
    if torch.onnx.is_in_onnx_export():
        # ONNX has no unfold: the windows are one Gather of whole time rows (contiguous C
        # floats each; a Gather along the channels-first time axis is a strided copy, 2-3x
        # slower) at constant indices (L_out, k). Shapes as Python ints and zero rows as
        # constants keep the graph free of shape arithmetic (F.pad records a dozen nodes)
        B, C, L = (int(n) for n in x.shape)
        L_out = (L + 2 * p - k) // stride + 1
        idx = torch.tensor([[t * stride + j for j in range(k)] for t in range(L_out)])
        z = torch.zeros(B, p, C, dtype=x.dtype)
        return torch.cat([z, x.transpose(1, 2), z], 1)[:, idx].reshape(B, L_out, k * C)
    return nn.functional.pad(x, (p, p)).unfold(2, k, stride).permute(0, 2, 3, 1).flatten(2)


def _time_major_ok(x: torch.Tensor) -> bool:
    # (the compiled sampler's ONNX export runs without grad, so it records this form too)
    return x.shape[-1] <= TIME_MAJOR_MAX_LEN and not torch.is_grad_enabled()


def conv1d_tm(x: torch.Tensor, conv: nn.Conv1d) -> torch.Tensor:
    """`conv(x)` for inference: x (B, C, L) -> (B, C_out, L_out), a transposed view. Short
    sequences as im2col in time-major order and one `linear`: at batch 1 that product is a
    matrix times a few columns, faster in this layout than F.conv1d's."""
    stride = conv.stride[0]
    if not _time_major_ok(x):
        return nn.functional.conv1d(x, conv.weight, conv.bias, stride=stride, padding=conv.padding)
    k = conv.kernel_size[0]
    if k == 1 and stride == 1:
        return nn.functional.linear(x.transpose(1, 2), conv.weight[:, :, 0], conv.bias).transpose(1, 2)
    cols = _windows(x, k, conv.padding[0], stride)
    return nn.functional.linear(cols, _time_major_weight(conv), conv.bias).transpose(1, 2)


def conv_transpose1d_tm(x: torch.Tensor, up: nn.ConvTranspose1d) -> torch.Tensor:
    """`up(x)` for inference, for the U-Net's 2x up-sampling (k=4, stride 2, padding 1): both
    output phases from one product over 3-wide windows. x (B, C, L) -> (B, C_out, 2L)."""
    if not _time_major_ok(x) or (up.kernel_size[0], up.stride[0], up.padding[0]) != (4, 2, 1):
        return nn.functional.conv_transpose1d(x, up.weight, up.bias, stride=up.stride, padding=up.padding)
    y = nn.functional.linear(_windows(x, 3, 1), _polyphase_weight(up))   # (B, L, 2 C_out): [even | odd]
    y = y.unflatten(2, (2, up.out_channels)).flatten(1, 2)               # (B, 2L, C_out)
    if up.bias is not None:
        y = y + up.bias
    return y.transpose(1, 2)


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

    def forward_tm(self, x: torch.Tensor) -> torch.Tensor:
        """`self(x)` with the convolution through `conv1d_tm` (inference)."""
        conv, norm = self[0], self[1]
        F = nn.functional
        return F.mish(F.group_norm(conv1d_tm(x, conv), norm.num_groups, norm.weight, norm.bias, norm.eps))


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

    def film_terms(self, obs_cond: Optional[torch.Tensor], step_emb: torch.Tensor) -> tuple:
        """FiLM (scale, bias) for S denoising steps at once: step_emb (S, B, E) of the S steps,
        obs_cond (B, G) or None. Returns (S, B, C, 1) tensors (scale None without predict_scale):
        the FiLM linear of every step in one matrix product, its observation part once."""
        lin = self.film[1]
        E = step_emb.shape[-1]
        f = nn.functional.linear(nn.functional.mish(step_emb), lin.weight[:, :E])  # (S, B, C)
        f = f + (lin.bias if obs_cond is None else self.obs_film(obs_cond, E))
        f = f.unsqueeze(-1)
        if self.predict_scale:
            return f[:, :, : self.c_out].contiguous(), f[:, :, self.c_out :].contiguous()
        return None, f.contiguous()

    def forward_film(self, x: torch.Tensor, scale: Optional[torch.Tensor], bias: torch.Tensor) -> torch.Tensor:
        """`forward` with the FiLM terms given (scale, bias: (B, C, 1) from `film_terms`)."""
        h = self.conv1.forward_tm(x)
        h = h + bias if scale is None else torch.addcmul(bias, h, scale)
        h = self.conv2.forward_tm(h)
        if isinstance(self.skip, nn.Identity):
            return h + x
        return h + conv1d_tm(x, self.skip)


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
        self.global_cond_dim = global_cond_dim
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

    def prepare_steps(self, global_cond: Optional[torch.Tensor], timesteps: torch.Tensor, batch: int) -> list:
        """FiLM terms of every block for a known sequence of S timesteps (a sampler's schedule):
        a list over steps of per-block (scale, bias), for `forward_steps`. The step embedding
        and the FiLM linears run once per sample for all steps (batched), not once per step."""
        ts = torch.as_tensor(timesteps).reshape(-1)
        S = ts.shape[0]
        emb = self.step_emb(ts.repeat_interleave(batch)).reshape(S, batch, -1)
        def per_step(f):  # (S, B, C, 1) -> S tensors (B, C, 1): in a graph one Split, not S Gathers and Squeezes
            return [None] * S if f is None else f.flatten(0, 1).split(batch)
        per_block = [tuple(map(per_step, b.film_terms(global_cond, emb))) for b in self.blocks()]
        return [[(sc[i], bi[i]) for sc, bi in per_block] for i in range(S)]

    def forward_steps(self, sample: torch.Tensor, films: list) -> torch.Tensor:
        """The network at one step, its FiLM terms `films` (one element of `prepare_steps`):
        the same function as `forward(sample, t, global_cond)`, fewer operations per step."""
        x = sample.transpose(1, 2)
        it = iter(films)
        skips = []
        for b1, b2, down in self.down:
            x = b1.forward_film(x, *next(it))
            x = b2.forward_film(x, *next(it))
            skips.append(x)
            if not isinstance(down, nn.Identity):
                x = conv1d_tm(x, down)
        for b in self.mid:
            x = b.forward_film(x, *next(it))
        for b1, b2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = b1.forward_film(x, *next(it))
            x = b2.forward_film(x, *next(it))
            x = conv_transpose1d_tm(x, up)
        x = conv1d_tm(self.final[0].forward_tm(x), self.final[1])
        return x.transpose(1, 2)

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
