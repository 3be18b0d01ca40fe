"""Every method of the bench's tables, as one `Method` record each in `METHODS`.

A record says what a row of the tables is: the policy configuration it trains (tactile encoder,
the pretraining that defines it, settings beyond the encoder), its label in the tables, its
line in `tacdex train --help`, the paper's figure where one is published, and a cost hint for
ordering the bench's jobs. `method_config`, `tacdex train`, the bench's defaults and
validation, its job graph and its report all read these records; nothing else lists methods.

The kinds: `policy` rows are Table I (the paper's methods, and `ours-load`, ours with a
hand-computed input beside its encoder); `ablation` rows are Table II (ours with its
canonical representation, its pretraining or one of its two losses taken away); `baseline`
rows stand beside Table I to show what a task allows without the methods' inputs (a blind
replay of one demonstration, proprioception alone, the privileged simulator state) or with a
hand-summed touch input in place of an encoder; `evaluation` rows are Table III, ours
evaluated with spatial or force information removed (observation transforms of the bench's
evaluation, `tacdex.bench.ablations`),
trained as nothing of their own; `withheld` rows are Table III trained, not only evaluated,
without that information (`tactile.ablation`, with the frozen encoder): what the information
is worth, where an evaluation row measures what its sudden absence breaks. `optional` rows run
only when asked for.

Methods whose encoder is defined by a force pretraining need `--pretrained ENC.pt` (a
checkpoint of `tacdex pretrain` with the matching node features and losses);
`tactile.require_pretrained=false` lifts that for smoke tests.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Literal, Optional, get_args

from .config import PRESETS, PolicyConfig, PolicyPatch, PretrainingObjective, TactileConfig, apply_overrides

if TYPE_CHECKING:  # torch is imported where a model is built, not by `tacdex --help` (which reads METHODS)
    from torch import nn

Kind = Literal["policy", "ablation", "baseline", "evaluation", "withheld"]
#: a force pretraining's node features (`tacdex pretrain --set model.feature=...`)
NodeFeature = Literal["canonical", "raw9", "no_cr"]


@dataclass(frozen=True)
class Pretraining:
    """What an encoder is pretrained with before the policy: a force pretraining (`tacdex
    pretrain`: node features and losses) or BYOL (`tacdex pretrain --method byol`)."""

    objective: PretrainingObjective
    feature: Optional[NodeFeature] = None  # a force pretraining's, None for BYOL's
    required: bool = True  # False: the encoder may also train from scratch with the policy

    def __post_init__(self) -> None:
        if self.objective not in get_args(PretrainingObjective):
            raise ValueError(f"pretraining objective must be one of {get_args(PretrainingObjective)}, got {self.objective!r}")
        if (self.feature is None) != (self.objective == "byol") or self.feature not in (None, *get_args(NodeFeature)):
            raise ValueError(f"a force pretraining names its node features (one of {get_args(NodeFeature)}), BYOL none; "
                             f"got {self.objective!r} with {self.feature!r}")

    @property
    def name(self) -> str:
        """The bench's name of the run (its directory under `pretrain/`)."""
        return self.objective if self.feature is None else f"{self.feature}-{self.objective}"


@dataclass(frozen=True)
class Method:
    """One row of the bench's tables, and the policy configuration it trains where it trains one."""

    name: str
    kind: Kind
    label: str  # its row in the bench's tables
    summary: str  # its line in `tacdex train --help`
    encoder: Optional[str] = None  # a name of tacdex.models.build_tactile_encoder
    pretraining: Optional[Pretraining] = None
    # PolicyConfig keys and their values, set after the encoder, before any override
    settings: PolicyPatch = PolicyPatch()
    # rough seconds per training step on one thread of this project's CPU: orders the bench's jobs
    step_s: float = 0.4
    paper: Optional[int] = None  # the published success rate (%, real robot, Table I's average)
    optional: bool = False  # left out of the bench's default lists: run when asked for
    trained: bool = True  # False: a row with no policy of its own (a replay, an evaluation of ours)
    ablation: Optional[str] = None  # an evaluation row's observation transform (tacdex.bench.ablations)

    def __post_init__(self) -> None:
        object.__setattr__(self, "settings", PolicyPatch.read(self.settings, f"method {self.name!r}: settings"))
        if self.kind not in get_args(Kind):
            raise ValueError(f"method {self.name!r}: kind must be one of {get_args(Kind)}, got {self.kind!r}")
        if (self.kind == "evaluation") != (self.ablation is not None) or (self.ablation is not None and self.trained):
            raise ValueError(f"method {self.name!r}: an evaluation row, and only one, names its ablation and is not trained")
        if self.pretraining is not None and self.encoder is None:
            raise ValueError(f"method {self.name!r}: a pretraining needs a tactile encoder")

    @property
    def require_pretrained(self) -> bool:
        return self.pretraining is not None and self.pretraining.required

    def config(self) -> PolicyConfig:
        """The method's PolicyConfig before any override."""
        p = self.pretraining
        cfg = PolicyConfig(method=self.name, tactile=TactileConfig(encoder=self.encoder, require_pretrained=self.require_pretrained,
                                                                   pretraining_variant=p.objective if p is not None else None))
        self.settings.apply(cfg)
        cfg.validate()
        return cfg


#: seconds per training step of a policy with a GAT encoder (the slowest), and of one with no camera
_GAT_S, _PROPRIO_S = 0.5, 0.15
_NO_CAMERA = PolicyPatch(("vision.backbone", "none"))


def _summed_touch(*components: str) -> PolicyPatch:
    """Hand-computed touch quantities over 8 frames, at the gain at which a policy reads them (on
    sort one ignored the net force at gain 1 and read it at 8: results/sort-net-force)."""
    return PolicyPatch(("tactile.net_force_frames", 8), ("tactile.net_force_gain", 8.0), ("tactile.net_force_components", components))


def _withheld(ablation: str) -> PolicyPatch:
    """Table III trained without one kind of touch information: applied where the frozen
    encoder's features are computed, so the encoder is frozen."""
    return PolicyPatch(("tactile.freeze", True), ("tactile.ablation", ablation))


_LOAD_Z = _summed_touch("load.z")  # the world-frame vertical load of the pads in contact (results/sort-load)
_FORCE = Pretraining("lf+nf", "canonical")

#: in the tables' row order
METHODS: dict[str, Method] = {m.name: m for m in (
    Method("ours", "policy", "Ours (canonical GAT + force pretraining)", "canonical GAT encoder + force pretraining",
           encoder="ours", pretraining=_FORCE, step_s=_GAT_S, paper=78),
    Method("tdex", "policy", "T-DEX", "T-DEX: CNN on the tactile image (BYOL checkpoint optional)",
           encoder="tdex", pretraining=Pretraining("byol", required=False), step_s=0.4, paper=63),
    Method("dp", "policy", "DP (no tactile)", "diffusion policy without tactile input", step_s=0.3, paper=53),
    Method("hato", "policy", "HATO", "HATO: MLP on flattened normalised forces", encoder="hato", step_s=0.35, paper=48),
    Method("gnn", "policy", "GNN (raw 9-D, no pretraining)", "GAT on the raw 9-D representation, no pretraining",
           encoder="gnn", step_s=_GAT_S, paper=0),
    Method("ours-load", "policy", "ours + load.z (hand-computed vertical load beside the encoder)",
           "ours + the hand-computed vertical load load.z beside its encoder",
           encoder="ours", pretraining=_FORCE, settings=_LOAD_Z, step_s=_GAT_S, optional=True),
    Method("replay", "baseline", "baseline: one demo replayed blind", "one demonstration's actions replayed open loop (no policy)",
           trained=False),
    Method("dp-proprio", "baseline", "baseline: proprioception only", "diffusion policy on proprioception only (no camera, no touch)",
           settings=_NO_CAMERA, step_s=_PROPRIO_S),
    Method("privileged", "baseline", "baseline: privileged state (no camera, no touch)",
           "proprioception + privileged simulator state (no camera, no touch)",
           settings=_NO_CAMERA + (("privileged_dim", -1),), step_s=_PROPRIO_S),
    Method("proprio-load", "baseline", "baseline: proprio + load.z (hand-computed vertical load)",
           "proprioception + the hand-computed vertical load load.z (no camera, no encoder)",
           settings=_NO_CAMERA + _LOAD_Z, step_s=_PROPRIO_S, optional=True),
    Method("proprio-sums", "baseline", "baseline: proprio + summed touch (net force, net torque, load.z)",
           "proprioception + the hand's summed touch: net force, net torque, load.z (no camera, no encoder)",
           settings=_NO_CAMERA + _summed_touch("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z", "load.z"),
           step_s=_PROPRIO_S, optional=True),
    Method("dp-moments", "baseline", "DP + contact moments (hand-computed pressure moments of each pad, no encoder)",
           "DP + each pad's hand-computed contact moments (no learned tactile encoder)",
           encoder="moments", step_s=0.3, optional=True),
    Method("ours-no-cr", "ablation", "w/o canonical representation", "ours without the canonical representation",
           encoder="no_cr", pretraining=Pretraining("lf+nf", "no_cr"), step_s=_GAT_S),
    Method("ours-no-pre", "ablation", "w/o pretraining", "ours without pretraining (encoder trained with the policy)",
           encoder="ours", step_s=_GAT_S),
    Method("ours-no-nf", "ablation", "w/o net-force loss", "ours pretrained without the net-force loss",
           encoder="ours", pretraining=Pretraining("lf", "canonical"), step_s=_GAT_S),
    Method("ours-no-lf", "ablation", "w/o local-force loss", "ours pretrained without the local-force loss",
           encoder="ours", pretraining=Pretraining("nf", "canonical"), step_s=_GAT_S),
    Method("ours+spatial", "evaluation", "w/o spatial information (sensor poses frozen)",
           "ours evaluated with the sensor poses of the episode's first frame", trained=False, ablation="spatial"),
    Method("ours+force", "evaluation", "w/o force information (forces zeroed)", "ours evaluated with every force zeroed",
           trained=False, ablation="force"),
    Method("ours-no-spatial", "withheld", "trained w/o spatial information (sensor poses held at the first frame)",
           "ours trained and run with the sensors at each episode's first joints (frozen encoder)",
           encoder="ours", pretraining=_FORCE, settings=_withheld("spatial"), step_s=_GAT_S, optional=True),
    Method("ours-no-force", "withheld", "trained w/o force information (forces zeroed)",
           "ours trained and run with every force zeroed (frozen encoder)",
           encoder="ours", pretraining=_FORCE, settings=_withheld("force"), step_s=_GAT_S, optional=True),
)}


def method_names(kind: Optional[Kind] = None, *, trained: Optional[bool] = None, optional: Optional[bool] = None) -> tuple[str, ...]:
    """The names in METHODS, in its order, of `kind`, and trained or optional where those are
    given (None: either)."""
    return tuple(n for n, m in METHODS.items() if (kind is None or m.kind == kind) and (trained is None or m.trained == trained)
                 and (optional is None or m.optional == optional))


#: the evaluation-time ablations of Table III (`tacdex.bench.ablations` transforms the observations for each)
EVAL_ABLATIONS: tuple[str, ...] = tuple(METHODS[n].ablation for n in method_names("evaluation"))


def evaluation_row(ablation: str) -> str:
    """The row of ours evaluated with `ablation`."""
    return next(n for n in method_names("evaluation") if METHODS[n].ablation == ablation)


def trained_method(name: str) -> Method:
    """The record of a method that trains a policy, or ValueError listing those."""
    m = METHODS.get(name)
    if m is None or not m.trained:
        why = f"{name!r} trains no policy of its own" if m is not None else f"unknown method {name!r}"
        raise ValueError(f"{why}; choose from {', '.join(method_names(trained=True))} "
                         f"(evaluation-time ablations {', '.join(EVAL_ABLATIONS)} are options of the bench's evaluation)")
    return m


def method_config(name: str, overrides: Optional[Iterable] = None, pretrained: Optional[str] = None,
                  preset: Optional[str] = None) -> PolicyConfig:
    """The config `name` trains: its record's, then the settings of `preset` (a name in
    PRESETS, recorded in the config) and `overrides` (a patch, pairs or ``KEY=VALUE`` texts),
    in that order."""
    m = trained_method(name)
    cfg = m.config()
    if preset is not None:
        cfg.preset = preset
        cfg.validate()  # an unknown name is refused before its settings are looked up
        overrides = list(PRESETS[preset]) + list(overrides or [])
    if pretrained is not None:
        if m.encoder is None:
            raise ValueError(f"method {name!r} has no tactile encoder: --pretrained does not apply")
        if m.pretraining is None:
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
