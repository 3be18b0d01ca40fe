"""What the three training loops share (`tacdex pretrain`, its BYOL variant, `tacdex train`):
the process group under torchrun, the learning-rate schedule, the moving average of the
weights, the early cost line and the loss pictures. Files, checkpoints and the resume rule
are `tacdex.runstate`'s.
"""
from __future__ import annotations

import copy
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Sequence

import torch
import torch.distributed as dist
from torch import nn

from .errors import InputError
from .runstate import save_figure


# -- processes -------------------------------------------------------------------------------
def dist_info() -> tuple[int, int]:
    """(rank, world size): (0, 1) outside a process group."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def resolve_device(name: str = "auto", local_rank: int | None = None) -> torch.device:
    """The torch device a training loop runs on: "auto" is this process's CUDA device where
    torch sees one, else the CPU; "cpu", "cuda" (the process's own) and "cuda:N" name one. The
    process's own is `local_rank`, by default torchrun's LOCAL_RANK (0 outside torchrun). A
    CUDA device that is not there is an `InputError` naming the setting, not a crash on the
    first tensor."""
    if local_rank is None:
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    name = str(name).strip().lower()
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return torch.device("cpu")
    if name != "cuda" and not (name.startswith("cuda:") and name[5:].isdigit()):
        raise InputError(f"device {name!r}: use 'auto', 'cpu', 'cuda' or 'cuda:N'")
    if not torch.cuda.is_available():
        raise InputError(f"device {name!r}: torch sees no CUDA device here (torch {torch.__version__}, "
                         f"built with CUDA {torch.version.cuda}); use 'cpu' or 'auto'")
    index = local_rank if name == "cuda" else int(name[5:])
    if index >= torch.cuda.device_count():
        raise InputError(f"device {name!r}: CUDA device {index} asked for, {torch.cuda.device_count()} present")
    return torch.device("cuda", index)


def to_device(t: torch.Tensor, device: torch.device) -> torch.Tensor:
    """`t` on `device`; a CPU tensor bound for a GPU goes through pinned memory, so that the
    copy is asynchronous and overlaps the step that runs while it lands."""
    if device.type == "cuda" and t.device.type == "cpu":
        return t.pin_memory().to(device, non_blocking=True)
    return t.to(device)


def setup_distributed(device: str = "auto") -> tuple[int, int, int]:
    """Under torchrun (WORLD_SIZE > 1) start the process group: nccl for a loop on CUDA
    (`device` "cuda", or "auto" where CUDA is), gloo otherwise. Returns (rank, world,
    local_rank)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and dist.is_available() and not dist.is_initialized():
        cuda = str(device).startswith("cuda") or (device == "auto" and torch.cuda.is_available())
        dist.init_process_group(backend="nccl" if cuda else "gloo")
    rank, world = dist_info()
    return rank, world, int(os.environ.get("LOCAL_RANK", "0"))


# -- schedule --------------------------------------------------------------------------------
LR_SCHEDULES = ("cosine", "constant")


def cpu_bf16_native() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX). Elsewhere torch
    emulates bf16 matrix products: the pretraining step took 20-22 s in bf16 against 0.9-1.6 s
    in fp32 on an AVX2 EPYC (benches/pretrain.py, session 13). Unknown (no /proc/cpuinfo):
    True, so that nothing warns on a guess."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
    except OSError:
        return True
    return "avx512_bf16" in flags or "amx_bf16" in flags


def lr_schedule(opt: torch.optim.Optimizer, name: str, total_steps: int, warmup_steps: int = 0,
                floor: float = 0.0) -> torch.optim.lr_scheduler.LambdaLR:
    """A linear warm-up over `warmup_steps`, then, for "cosine", a half cosine from the base
    rate down to `floor` x the base rate at `total_steps`; "constant" stays at the base rate.
    With floor 0 "cosine" gives the same factors as diffusers' cosine schedule with warm-up
    (the published policy's)."""
    if name not in LR_SCHEDULES:
        raise ValueError(f"unknown learning-rate schedule {name!r}; choose from {', '.join(LR_SCHEDULES)}")

    def factor(step: int) -> float:
        if step < warmup_steps:
            return float(step) / float(max(1, warmup_steps))
        if name == "constant":
            return 1.0
        progress = min(1.0, float(step - warmup_steps) / float(max(1, total_steps - warmup_steps)))
        return floor + (1 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


class EMA:
    """Exponential moving average of a model's parameters and buffers with the warm-up
    schedule decay = 1 - (1 + step / inv_gamma) ** -power (power 0.75 as published)."""

    def __init__(self, model: nn.Module, power: float = 0.75, inv_gamma: float = 1.0, max_decay: float = 0.9999, update_after_step: int = 0):
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.power, self.inv_gamma, self.max_decay, self.after = power, inv_gamma, max_decay, update_after_step
        self.step = 0

    def decay(self, step: int) -> float:
        s = max(0, step - self.after - 1)
        if s <= 0:
            return 0.0
        return float(min(self.max_decay, max(0.0, 1 - (1 + s / self.inv_gamma) ** -self.power)))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = self.decay(self.step)
        src = model.state_dict()
        floats, float_src = [], []
        for k, v in self.model.state_dict().items():
            if v.dtype.is_floating_point:
                floats.append(v)
                float_src.append(src[k].detach())
            else:
                v.copy_(src[k])
        if floats:  # one multi-tensor kernel instead of a loop over hundreds of tensors
            torch._foreach_mul_(floats, d)
            torch._foreach_add_(floats, float_src, alpha=1 - d)
        self.step += 1


# -- progress --------------------------------------------------------------------------------
class CostProbe:
    """Says once, early in a run, what the rest of it will cost on this machine: the wall
    time of its first `after` steps, data loading included, times the steps left. The
    progress bar's estimate moves with every step; this line stays in the log."""

    def __init__(self, what: str, total_steps: int, start_step: int, enabled: bool = True, after: int = 20):
        self.what, self.total, self.start, self.after = what, total_steps, start_step, after
        self.enabled = enabled and total_steps - start_step > after
        self.t0 = time.perf_counter()

    def step(self, step: int) -> None:
        if not self.enabled or step - self.start < self.after:
            return
        self.enabled = False
        per = (time.perf_counter() - self.t0) / (step - self.start)
        left = (self.total - step) * per
        took = f"{left / 60:.0f} min" if left < 5400 else f"{left / 3600:.1f} h"
        msg = (f"[cost] {self.what}: {1000 * per:.0f} ms a step over the first {step - self.start} steps; "
               f"the {self.total - step} steps left take about {took} here")
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr)


# -- pictures --------------------------------------------------------------------------------
@dataclass
class Curve:
    label: str
    points: Sequence[tuple]  # (step, value); a value None leaves a gap
    style: str = "-"
    marker: str | None = None


@dataclass
class Panel:
    title: str
    ylabel: str = ""
    curves: list = field(default_factory=list)
    log: bool = True


def plot_curves(path: str | os.PathLike, panels: Sequence[Panel], title: str = "") -> None:
    """Loss curves, one axes per panel side by side, written as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        for c in panel.curves:
            if not c.points or all(v is None for _, v in c.points):
                continue
            steps = [s for s, _ in c.points]
            ax.plot(steps, [math.nan if v is None else v for _, v in c.points], c.style, label=c.label, marker=c.marker)
        if panel.log and ax.lines:
            ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.set_ylabel(panel.ylabel)
        ax.set_title(panel.title)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
