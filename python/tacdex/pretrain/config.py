"""Typed pretraining configuration. Defaults reproduce the published 3DTacDex settings;
every deviation is a named option, off by default."""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from typing import ClassVar, Iterable, Literal, Optional, get_args

from .. import config_overrides
from ..runstate import atomic_write_json


# the string choices of the config: PretrainConfig.validate refuses any other value
Feature = Literal["canonical", "raw9", "no_cr"]  # node features: the canonical 12-D ones, raw 9-D, no canonical representation
Backend = Literal["dense", "pyg"]
Objective = Literal["lf+nf", "lf", "nf"]
LRSchedule = Literal["cosine", "constant"]  # runtime.LR_SCHEDULES
Precision = Literal["fp32", "bf16"]


@dataclass
class ModelConfig:
    feature: Feature = "canonical"
    num_layers: int = 3
    heads: int = 4
    channels: int = 32                # per head; 4 x 32 = 128 concatenated
    decoder_heads: int = 1            # the decoder: one GAT layer to the input dimension
    backend: Backend = "dense"        # "dense" (fixed-topology fast path) | "pyg" (GATConv message passing)
    compile: bool = False             # torch.compile the dense GAT kernels (opt-in: compiling takes minutes)


@dataclass
class ObjectiveConfig:
    objective: Objective = "lf+nf"    # "lf+nf" (published) | "lf" (local force only) | "nf" (net force only)
    lf_weight: float = 1.0
    nf_weight: float = 1.0
    mask_rate: float = 0.01           # of all nodes in a batch
    mask_value: float = -1.0          # the masked nodes' force columns are set to this (published)
    fast_reencode: bool = True        # re-encode only the sensor blocks the substitution changed (exact)
    detach_substitution: bool = False # stop the net-force gradient at the substituted reconstructions (published: flows)


@dataclass
class AugmentConfig:
    rotation: bool = True             # one random base rotation per training sample (xyz Euler angles uniform in [0, 2pi), published)


@dataclass
class OptimConfig:
    lr: float = 1e-3
    weight_decay: float = 0.0
    batch_size: int = 512
    steps: int = 20000                # optimisation steps in total
    lr_schedule: LRSchedule = "cosine"  # "cosine" (to lr_min over `steps`) | "constant"
    lr_min: float = 0.0
    precision: Precision = "fp32"     # "fp32" | "bf16" (CPU autocast; an option, not the published setting)
    fused_adam: bool = True           # torch's fused Adam kernel (the same update; ~5x cheaper on CPU than foreach)


@dataclass
class DataConfig:
    val_fraction: float = 0.1         # of episodes, held out for evaluation
    split_seed: int = 0
    cache_dir: Optional[str] = None   # default: <data>/.tacdex_cache (or <out>/cache if not writable)


@dataclass
class RunConfig:
    eval_every: int = 500
    log_every: int = 20
    save_every: int = 500
    eval_batches: int = 0             # 0 = the whole validation split
    seed: int = 0
    num_threads: int = 0              # 0: leave torch's default
    progress: bool = True
    device: str = "auto"              # "auto" (CUDA where torch sees it), "cpu", "cuda", "cuda:N"


@dataclass
class PretrainConfig:
    #: options of earlier versions that no run used (`config_overrides.Retired`)
    RETIRED: ClassVar[dict] = {
        "objective.mask_mode": config_overrides.Retired("value", "results/sort-pretrain/README.md"),
        "objective.remask": config_overrides.Retired(False, "results/sort-pretrain/README.md"),
        "objective.replace_rate": config_overrides.Retired(0.0, "results/sort-pretrain/README.md"),
        "augment.rotation_dist": config_overrides.Retired("euler", "results/sort-pretrain/README.md"),
    }
    model: ModelConfig = field(default_factory=ModelConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    data: DataConfig = field(default_factory=DataConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict:
        return config_overrides.to_plain(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PretrainConfig":
        cfg = config_overrides.from_dict(cls, d)
        cfg.validate()
        return cfg

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PretrainConfig":
        with open(path) as f:
            return cls.from_dict(json.load(f))

    def save(self, path: str | os.PathLike) -> None:
        atomic_write_json(self.to_dict(), path)

    def override(self, items: Iterable[str]) -> "PretrainConfig":
        """Apply ``section.key=value`` overrides (`tacdex.config_overrides`) in place."""
        new = config_overrides.apply_overrides(self, items)
        new.validate()
        for f in dataclasses.fields(self):
            setattr(self, f.name, getattr(new, f.name))
        return self

    def validate(self) -> None:
        o, m = self.objective, self.model
        if o.objective not in get_args(Objective):
            raise ValueError(f"objective.objective must be 'lf+nf', 'lf' or 'nf', got {o.objective!r}")
        if not 0.0 <= o.mask_rate < 1.0:
            raise ValueError(f"objective.mask_rate must be in [0, 1), got {o.mask_rate}")
        if o.objective != "nf" and o.mask_rate <= 0:
            raise ValueError("local-force prediction needs objective.mask_rate > 0")
        if m.feature not in get_args(Feature):
            raise ValueError(f"model.feature must be 'canonical', 'raw9' or 'no_cr', got {m.feature!r}")
        if m.backend not in get_args(Backend):
            raise ValueError(f"model.backend must be 'dense' or 'pyg', got {m.backend!r}")
        if self.optim.precision not in get_args(Precision):
            raise ValueError(f"optim.precision must be 'fp32' or 'bf16', got {self.optim.precision!r}")
        if self.optim.lr_schedule not in get_args(LRSchedule):
            raise ValueError(f"optim.lr_schedule must be 'cosine' or 'constant', got {self.optim.lr_schedule!r}")
        if self.optim.batch_size < 1 or self.optim.steps < 1:
            raise ValueError("optim.batch_size and optim.steps must be >= 1")
        for name in ("eval_every", "log_every", "save_every"):
            if getattr(self.run, name) < 1:
                raise ValueError(f"run.{name} must be >= 1 (a step count), got {getattr(self.run, name)}")

