"""Min-max normaliser to [-1, 1], fitted on the data set and saved with the checkpoint.

One `RangeNormalizer` per key (per-dimension scale and offset kept as buffers, so they travel
in the model's state dict). Dimensions whose range in the data is below `eps` (constants) are
mapped to 0 and un-normalised back to the constant, instead of dividing by ~0.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch
from torch import nn


class RangeNormalizer(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.dim = int(dim)
        self.eps = float(eps)
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("offset", torch.zeros(dim))
        self.register_buffer("data_min", torch.full((dim,), -1.0))
        self.register_buffer("data_max", torch.ones(dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, data) -> "RangeNormalizer":
        x = torch.as_tensor(np.asarray(data), dtype=torch.float64).reshape(-1, self.dim)
        if x.shape[0] == 0:
            raise ValueError("cannot fit a normaliser on an empty data set")
        if not torch.isfinite(x).all():
            raise ValueError("cannot fit a normaliser: the data contain NaN or inf")
        lo, hi = x.min(0).values, x.max(0).values
        rng = hi - lo
        const = rng < self.eps
        scale = torch.where(const, torch.ones_like(rng), 2.0 / rng.clamp_min(self.eps))
        # constant dims: y = x - lo  (== 0 on the data), so the inverse restores the constant
        offset = torch.where(const, -lo, -1.0 - scale * lo)
        self.scale.copy_(scale.float())
        self.offset.copy_(offset.float())
        self.data_min.copy_(lo.float())
        self.data_max.copy_(hi.float())
        self.fitted.fill_(True)
        return self

    def _check(self, x: torch.Tensor) -> None:
        if not bool(self.fitted):
            raise RuntimeError("normaliser used before fit() (or before loading a fitted state dict)")
        if x.shape[-1] != self.dim:
            raise ValueError(f"normaliser expects last dimension {self.dim}, got shape {tuple(x.shape)}")

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        self._check(x)
        return x * self.scale + self.offset

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        self._check(y)
        return (y - self.offset) / self.scale

    forward = normalize


class Normalizer(nn.Module):
    """A dict of per-key `RangeNormalizer`s (keys such as "action", "proprio")."""

    def __init__(self, dims: Mapping[str, int], eps: float = 1e-6):
        super().__init__()
        self.norms = nn.ModuleDict({k: RangeNormalizer(d, eps) for k, d in dims.items()})

    def fit(self, data: Mapping[str, np.ndarray]) -> "Normalizer":
        for k in self.norms:
            if k not in data:
                raise KeyError(f"normaliser fit: key {k!r} missing from the data (have {sorted(data)})")
            self.norms[k].fit(data[k])
        return self

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return self.norms[key].normalize(x)

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:
        return self.norms[key].unnormalize(y)

    def __contains__(self, key: str) -> bool:
        return key in self.norms
