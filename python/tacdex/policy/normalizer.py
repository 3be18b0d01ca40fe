"""Range normaliser to [-1, 1], fitted on the data set and saved with the checkpoint.

A plain min-max normaliser fails in closed loop, which the offline loss never shows:

- a dimension that never changes in the demonstrations (a joint nobody commands) keeps scale 1,
  so whatever the network outputs for it is executed in raw units;
- a dimension that barely changes (a joint moving by 0.001-0.02 rad) gets scale 2/range, i.e.
  100-1400: in a rollout the normalised proprioception drifts to hundreds, far outside anything
  the network has seen.

So each dimension has a *kind* (`m`, `rad`, `quat`, `counts`, `state` for privileged
simulator state, `tactile_force` / `tactile_torque` for the net-force input, `steps` for the episode clock, or `none`), and a kind has a
floor on its range in native units (`RANGE_FLOOR`). The fitted map is centred on the data's
mid-range and scaled by 2 / max(range, floor): data stay inside [-1, 1], and a deviation of one
floor in closed loop moves the normalised value by at most 2. Action dimensions that are
constant in the data are *held*: un-normalising returns the constant whatever the network
predicts. `report()` says which dims were held or floored.

`RangeMonitor` counts, during rollouts, how far normalised observations leave [-1, 1] — the
first thing to look at when a policy fails on the robot.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence

import numpy as np
import torch
from torch import nn

from .observation import NormalizerSpec

#: Smallest range (native units) a dimension of each kind is normalised over.
#: `tactile_force` / `tactile_torque`: the core's net force (raw counts / divisor, so 0.1 is
#: 5 counts at the PaXini divisor of 50) and net torque (those units times metres).
RANGE_FLOOR = {"m": 0.02, "rad": 0.05, "quat": 0.05, "counts": 5.0, "state": 0.02, "tactile_force": 0.1,
               "tactile_torque": 0.005, "steps": 1.0, "none": 1e-6}
#: A dimension whose data range is below this is constant (held, for actions).
CONSTANT_EPS = 1e-6


def _floors(kinds: Sequence[str]) -> torch.Tensor:
    unknown = sorted(set(kinds) - set(RANGE_FLOOR))
    if unknown:
        raise ValueError(f"unknown quantity kinds {unknown}: use {sorted(RANGE_FLOOR)}")
    return torch.tensor([RANGE_FLOOR[k] for k in kinds], dtype=torch.float64)


class RangeNormalizer(nn.Module):
    """Per-dimension affine map y = x * scale + offset, with floored ranges and held constants.

    kinds: one quantity kind per dimension (default "none": no floor beyond CONSTANT_EPS).
    hold_constant: constant dims un-normalise to their constant (for actions)."""

    def __init__(self, dim: int, kinds: Optional[Sequence[str]] = None, hold_constant: bool = False,
                 names: Optional[Sequence[str]] = None):
        super().__init__()
        self.dim = int(dim)
        kinds = list(kinds) if kinds is not None else ["none"] * self.dim
        if len(kinds) != self.dim:
            raise ValueError(f"{len(kinds)} quantity kinds for a normaliser of dimension {self.dim}")
        self.kinds = kinds
        self.names = list(names) if names is not None else [str(i) for i in range(self.dim)]
        if len(self.names) != self.dim:
            raise ValueError(f"{len(self.names)} names for a normaliser of dimension {self.dim}")
        self.hold_constant = bool(hold_constant)
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("offset", torch.zeros(dim))
        self.register_buffer("data_min", torch.full((dim,), -1.0))
        self.register_buffer("data_max", torch.ones(dim))
        self.register_buffer("held", torch.zeros(dim, dtype=torch.bool))
        self.register_buffer("floored", torch.zeros(dim, dtype=torch.bool))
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
        floor = _floors(self.kinds).clamp_min(CONSTANT_EPS)
        span = torch.maximum(rng, floor)
        # a constant of a kind without a floor keeps scale 1 (there is no scale to guess)
        span = torch.where((rng < CONSTANT_EPS) & (floor <= CONSTANT_EPS), torch.full_like(span, 2.0), span)
        scale = 2.0 / span
        offset = -(lo + hi) / 2 * scale
        self.scale.copy_(scale.float())
        self.offset.copy_(offset.float())
        self.data_min.copy_(lo.float())
        self.data_max.copy_(hi.float())
        const = rng < CONSTANT_EPS
        self.held.copy_(const if self.hold_constant else torch.zeros_like(const))
        self.floored.copy_((rng < floor) & ~self.held)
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
        x = (y - self.offset) / self.scale
        if self.hold_constant:
            x = torch.where(self.held, self.data_min, x)
        return x

    forward = normalize

    def report(self) -> dict:
        """Which dims are held (constant) or floored (range below their kind's floor)."""
        held = [self.names[i] for i in torch.nonzero(self.held).flatten().tolist()]
        floored = [self.names[i] for i in torch.nonzero(self.floored).flatten().tolist()]
        return {"held": held, "floored": floored}


class Normalizer(nn.Module):
    """A dict of per-key `RangeNormalizer`s (keys such as "action", "proprio")."""

    def __init__(self, specs: Mapping[str, "NormalizerSpec | int"]):
        super().__init__()
        norms = {}
        for k, s in specs.items():
            if isinstance(s, int):
                s = NormalizerSpec(["none"] * s, [f"{k}[{i}]" for i in range(s)])
            norms[k] = RangeNormalizer(s.dim, s.kinds, s.hold_constant, s.names)
        self.norms = nn.ModuleDict(norms)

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

    def report(self) -> dict:
        return {k: n.report() for k, n in self.norms.items()}

    def __contains__(self, key: str) -> bool:
        return key in self.norms


@dataclass
class RangeMonitor:
    """How far normalised observations leave the training range [-1, 1] during rollouts.

    `update` takes one frame's normalised vector; `summary` gives the number of frames, how
    many had any dim beyond `tolerance` (|y| > 1 + tolerance), the largest |y| seen and the
    worst dims by name. `Policy` warns once per episode when a frame goes past `warn_at`."""

    names: list
    tolerance: float = 0.1
    warn_at: float = 3.0
    frames: int = 0
    frames_out: int = 0
    max_abs: np.ndarray = field(default=None)  # type: ignore[assignment]
    out_count: np.ndarray = field(default=None)  # type: ignore[assignment]
    warned: bool = False

    def __post_init__(self):
        self.reset()

    def reset(self) -> None:
        self.frames = self.frames_out = 0
        self.max_abs = np.zeros(len(self.names))
        self.out_count = np.zeros(len(self.names), dtype=np.int64)
        self.warned = False

    def update(self, y: np.ndarray, key: str = "observation") -> None:
        a = np.abs(np.asarray(y, dtype=np.float64).reshape(-1))
        if a.shape[0] != len(self.names):
            raise ValueError(f"range monitor of {len(self.names)} dims got a vector of {a.shape[0]}")
        self.frames += 1
        out = a > 1.0 + self.tolerance
        self.out_count += out
        self.frames_out += int(out.any())
        np.maximum(self.max_abs, a, out=self.max_abs)
        if not self.warned and a.max() > self.warn_at:
            self.warned = True
            worst = ", ".join(f"{self.names[i]} ({a[i]:.1f})" for i in np.argsort(-a)[:3] if a[i] > self.warn_at)
            warnings.warn(f"normalised {key} far outside the training range [-1, 1]: {worst}. The policy is "
                          "extrapolating; check these dims against the demonstrations (policy.range_report())",
                          RuntimeWarning, stacklevel=3)

    def summary(self, top: int = 5) -> dict:
        order = np.argsort(-self.max_abs)[:top]
        return {
            "frames": int(self.frames),
            "frames_out": int(self.frames_out),
            "fraction_out": round(self.frames_out / self.frames, 4) if self.frames else 0.0,
            "max_abs": round(float(self.max_abs.max()), 3) if self.frames else 0.0,
            "worst": [{"dim": self.names[i], "max_abs": round(float(self.max_abs[i]), 3), "frames_out": int(self.out_count[i])}
                      for i in order if self.frames and self.max_abs[i] > 1.0 + self.tolerance],
        }
