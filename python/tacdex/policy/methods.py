"""The methods of the paper's tables as named policy configurations.

| name          | tactile encoder (tacdex.models)   | pretraining of the encoder            |
| ------------- | --------------------------------- | ------------------------------------- |
| `ours`        | GAT on the canonical 12-D layout  | masked local force + net force        |
| `dp`          | none (vision + proprioception)    | -                                     |
| `hato`        | MLP on flattened forces           | none                                  |
| `tdex`        | CNN on the tactile image          | BYOL (optional checkpoint)            |
| `gnn`         | GAT on the raw 9-D layout         | none                                  |
| `ours-no-cr`  | GAT, raw taxel positions in 12-D  | masked local force + net force        |
| `ours-no-pre` | GAT on the canonical layout       | none (trained with the policy)        |
| `ours-no-nf`  | GAT on the canonical layout       | local force only                      |
| `ours-no-lf`  | GAT on the canonical layout       | net force only                        |

Baseline rows that show what a task allows without the methods' inputs (not in the paper):

| `dp-proprio`  | none, and no camera: proprioception only                                   |
| `privileged`  | none, no camera: proprioception + the simulator's privileged state (object |
|               | pose, the task's hidden variable); `privileged_dim` is set from the data   |
Rows with a hand-computed touch input, labelled as such (not the paper's method):

| `ours-load`   | ours + the world-frame vertical load of the pads in contact (`load.z`,     |
|               | over 8 frames) beside its encoder                                          |
| `proprio-load`| none, no camera: proprioception + `load.z`: what that scalar alone does    |
| `dp-moments`  | DP + each pad's contact moments (pressure-weighted centre and spread of    |
|               | its taxels' palm-frame positions, log total pressure): no learned encoder  |
| `proprio-sums`| none, no camera: proprioception + every hand-summed touch quantity (net    |
|               | force and torque in the palm frame, the world-frame load `load.z`), over   |
|               | 8 frames: what a magnitude alone tells, on a task decided by a pattern     |

Methods whose encoder is defined by its pretraining (`ours`, `ours-no-cr`, `ours-no-nf`,
`ours-no-lf`) need `--pretrained ENC.pt` (a checkpoint of `tacdex pretrain` run with the
matching losses); `tactile.require_pretrained=false` lifts that for smoke tests.

The evaluation-time ablations `spatial` and `force` are not trained: they are options of
`Policy.load(path, ablation=...)` applied to an `ours` policy (see obs_encoder.py).
"""
from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Optional

from .config import PolicyConfig, TactileConfig, apply_overrides

if TYPE_CHECKING:  # torch is imported where a model is built, not by `tacdex --help` (which reads METHODS)
    from torch import nn

# name -> (encoder name, require_pretrained, pretraining variant, description)
METHODS: dict[str, tuple[Optional[str], bool, Optional[str], str]] = {
    "dp-proprio": (None, False, None, "diffusion policy on proprioception only (no camera, no touch)"),
    "privileged": (None, False, None, "proprioception + privileged simulator state (no camera, no touch)"),
    "ours-load": ("ours", True, "lf+nf", "ours + the hand-computed vertical load load.z beside its encoder"),
    "proprio-load": (None, False, None, "proprioception + the hand-computed vertical load load.z (no camera, no encoder)"),
    "proprio-sums": (None, False, None, "proprioception + the hand's summed touch: net force, net torque, load.z (no camera, no encoder)"),
    "dp-moments": ("moments", False, None, "DP + each pad's hand-computed contact moments (no learned tactile encoder)"),
    "ours": ("ours", True, "lf+nf", "canonical GAT encoder + force pretraining"),
    "dp": (None, False, None, "diffusion policy without tactile input"),
    "hato": ("hato", False, None, "HATO: MLP on flattened normalised forces"),
    "tdex": ("tdex", False, "byol", "T-DEX: CNN on the tactile image (BYOL checkpoint optional)"),
    "gnn": ("gnn", False, None, "GAT on the raw 9-D representation, no pretraining"),
    "ours-no-cr": ("no_cr", True, "lf+nf", "ours without the canonical representation"),
    "ours-no-pre": ("ours", False, None, "ours without pretraining (encoder trained with the policy)"),
    "ours-no-nf": ("ours", True, "lf", "ours pretrained without the net-force loss"),
    "ours-no-lf": ("ours", True, "nf", "ours pretrained without the local-force loss"),
}


#: the hand-computed vertical load over 8 frames, at the gain at which a policy reads it (results/sort-load)
LOAD_Z = ("tactile.net_force_frames=8", "tactile.net_force_gain=8", "tactile.net_force_components=('load.z',)")

#: config overrides that define a method beyond its tactile encoder
METHOD_SETTINGS: dict[str, tuple[str, ...]] = {
    "dp-proprio": ("vision.backbone=none",),
    "privileged": ("vision.backbone=none", "privileged_dim=-1"),
    "ours-load": LOAD_Z,
    "proprio-load": ("vision.backbone=none",) + LOAD_Z,
    "proprio-sums": ("vision.backbone=none", "tactile.net_force_frames=8", "tactile.net_force_gain=8",
                     "tactile.net_force_components=('force.x','force.y','force.z','torque.x','torque.y','torque.z','load.z')"),
}


def method_names() -> list[str]:
    return list(METHODS)


def method_config(name: str, overrides: Optional[list[str]] = None, pretrained: Optional[str] = None) -> PolicyConfig:
    if name not in METHODS:
        from .config import EVAL_ABLATIONS

        raise ValueError(f"unknown method {name!r}; choose from {', '.join(METHODS)} "
                         f"(evaluation-time ablations {', '.join(EVAL_ABLATIONS)} are options of Policy.load)")
    enc, req, variant, _ = METHODS[name]
    cfg = PolicyConfig(method=name, tactile=TactileConfig(encoder=enc, require_pretrained=req, pretraining_variant=variant))
    cfg = apply_overrides(cfg, list(METHOD_SETTINGS.get(name, ())))
    if pretrained is not None:
        if enc is None:
            raise ValueError(f"method {name!r} has no tactile encoder: --pretrained does not apply")
        if name in ("ours-no-pre", "gnn", "hato", "dp-moments"):
            raise ValueError(f"method {name!r} is defined without pretraining: drop --pretrained")
        cfg.tactile.pretrained = str(pretrained)
    cfg = apply_overrides(cfg, overrides or [])
    cfg.validate()
    return cfg


def build_tactile_encoder(cfg: PolicyConfig) -> Optional[nn.Module]:
    t = cfg.tactile
    if t.encoder is None:
        return None
    from tacdex import models

    enc = models.build_tactile_encoder(t.encoder, **copy.deepcopy(t.encoder_cfg))
    for attr in ("out_dim", "input_keys"):
        if not hasattr(enc, attr):
            raise TypeError(f"tactile encoder {t.encoder!r} lacks .{attr}")
    return enc


def load_pretrained_encoder(enc: nn.Module, cfg: PolicyConfig) -> None:
    t = cfg.tactile
    if t.pretrained:
        from tacdex import models

        models.load_pretrained(enc, t.pretrained)
    elif t.require_pretrained:
        raise ValueError(
            f"method {cfg.method!r} uses a pretrained tactile encoder ({t.pretraining_variant} pretraining): "
            f"pass --pretrained DIR/encoder from `tacdex pretrain --out DIR` (or tactile.require_pretrained=false to train "
            f"it from scratch)"
        )


def build_model(cfg: PolicyConfig, load_pretrained: bool = True):
    """The `DiffusionPolicyModel` of a configuration (the pretrained encoder loaded when
    `load_pretrained`; a checkpoint being restored passes False)."""
    from .model import DiffusionPolicyModel

    enc = build_tactile_encoder(cfg)
    if enc is not None and load_pretrained:
        load_pretrained_encoder(enc, cfg)
    if enc is not None and cfg.tactile.freeze:
        for p in enc.pretrained_part().parameters():
            p.requires_grad_(False)
    model = DiffusionPolicyModel(cfg, enc)
    if load_pretrained and cfg.vision.resnet_weights:
        from .vision import load_resnet_weights

        load_resnet_weights(model.obs_encoder.vision, cfg.vision.resnet_weights)
    if cfg.vision.freeze and model.obs_encoder.vision is not None:
        for p in model.obs_encoder.vision.parameters():
            p.requires_grad_(False)
    return model
