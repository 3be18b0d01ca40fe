"""Typed configuration of the visuo-tactile diffusion policy.

Every artifact (checkpoint, policy file) stores the full `PolicyConfig` as a plain dict, and
every field can be overridden from the command line as `--set section.field=value`
(e.g. `--set unet.down_dims=[256,512,1024] --set train.batch_size=32`).

Defaults follow diffusion_policy's published settings where the issue names them (DDPM 100
steps, squaredcos_cap_v2, epsilon prediction, DDIM 16 steps at inference, horizon 16, 2
observation steps, 8 action steps, EMA power 0.75, AdamW lr 1e-4 with cosine decay and
warm-up). The U-Net widths are smaller than diffusion_policy's (256, 512, 1024) by default so
that `act` fits the 5 Hz control budget on a 2-core CPU; `benches/policy.py` prints both.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import ClassVar, Iterable, Literal, Optional, get_args

from .. import config_overrides
from .arm_hand import arm_hand_dim
from .net_force_input import DEFAULT_COMPONENTS as NET_FORCE_DEFAULT, NAMES as NET_FORCE_NAMES

#: The hand a policy is for unless its config names another (a shipped name or a path).
DEFAULT_HAND = "leap_paxini"
#: Encoders sized by the hand (taxel count, feature columns): they are built for `PolicyConfig.hand`.
HAND_SIZED_ENCODERS = ("ours", "gnn", "no_cr", "hato", "moments")


# the string choices of the config: PolicyConfig.validate refuses any other value
PredictionType = Literal["epsilon", "sample"]  # what the U-Net predicts: the noise, or the clean actions
Backbone = Literal["resnet", "dinov2", "none"]
Pool = Literal["avg", "spatial_softmax"]
FeatureNorm = Literal["none", "layer", "data", "whiten"]
WindowInput = Literal["mean", "frame+mean"]
TactileAblation = Literal["force", "spatial"]  # Table III trained without one kind of touch information
CameraPrecision = Literal["fp32", "bf16", "auto"]  # the camera encoder's arithmetic in training
LRSchedule = Literal["cosine", "constant"]  # runtime.LR_SCHEDULES, which torch's import keeps out of here
PretrainingObjective = Literal["lf+nf", "lf", "nf", "byol"]
Preset = Literal["paper", "cpu"]  # the names of PRESETS


@dataclass
class DiffusionConfig:
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: PredictionType = "epsilon"
    clip_sample: bool = True
    num_inference_steps: int = 16


@dataclass
class UnetConfig:
    down_dims: tuple = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    cond_predict_scale: bool = True  # FiLM scale and bias (False: bias only)


@dataclass
class VisionConfig:
    backbone: Backbone = "resnet"  # "resnet" (small GroupNorm ResNet, from scratch), "dinov2", "none"
    image_size: tuple = (96, 96)  # (H, W) of the camera images in the data
    crop_size: tuple = (84, 84)  # random crop in training, centre crop at inference
    random_crop: bool = True
    # resize the crop to (H, W) before the network (None: keep it): a 48x48 input costs the
    # convolutions a third of 84x84, and spatial-softmax keypoints stay sub-pixel
    resize: Optional[tuple] = None
    widths: tuple = (32, 64, 128, 256)  # resnet stage widths
    blocks_per_stage: int = 1
    feature_dim: int = 128
    # "avg": global average pooling; "spatial_softmax": keypoints (expected x, y of each of
    # `keypoints` softmax maps) as in diffusion_policy's robomimic encoder: image positions
    # come out directly instead of having to be learned from pooled features
    pool: Pool = "avg"
    keypoints: int = 32

    def __post_init__(self):
        if self.backbone is None:  # `--set vision.backbone=none` parses as None: no camera
            self.backbone = "none"
    dinov2_path: Optional[str] = None  # local directory with a transformers Dinov2Model
    # a state dict for the resnet backbone (same widths, pool, keypoints, feature_dim) to
    # start training from, e.g. `python -m tacdex.experiments.vision_readout --save-encoder`
    resnet_weights: Optional[str] = None
    # keep the resnet's weights fixed in training (with resnet_weights: a pretrained encoder
    # whose features the policy reads, as tactile.freeze does for the touch encoder)
    freeze: bool = False
    dinov2_finetune: bool = False


TACTILE_FEATURE_NORMS = get_args(FeatureNorm)
TACTILE_WINDOW_INPUTS = get_args(WindowInput)
TACTILE_ABLATIONS = get_args(TactileAblation)


@dataclass
class TactileConfig:
    encoder: Optional[str] = "ours"  # a name of tacdex.models.build_tactile_encoder, or None
    encoder_cfg: dict = field(default_factory=dict)  # passed to build_tactile_encoder
    pretrained: Optional[str] = None  # encoder checkpoint from `tacdex pretrain`
    require_pretrained: bool = False  # the method is defined with a pretrained encoder
    pretraining_variant: Optional[PretrainingObjective] = None  # which pretraining it expects
    # the encoder's pretrained part (the GAT of the GAT encoders, the whole of the others)
    # is not trained; training then computes its output once per frame (train.py)
    freeze: bool = False
    lr: Optional[float] = None  # None: 1e-5 with a pretrained encoder (adaptac-dex), else train.lr
    # "layer": a LayerNorm on the encoder's output; "data" (with `freeze`): the frozen part's
    # output standardised per feature by the training data's mean and std before the rest of
    # the encoder (a trained projection's output varied by 0.04 from episode to episode around
    # a constant, LayerNorm or not: results/ridge); "whiten" (with `freeze`): standardised,
    # then projected on the training data's top `whiten_dim` principal components, each scaled
    # to unit variance, and a new Linear takes them in place of the encoder's own head (so the
    # projection's gradient is not dominated by the features' shared variation: on ridge the
    # ridge lies in the embeddings' covariance, not in their class means: results/ridge);
    # "none": the published policy
    feature_norm: FeatureNorm = "none"
    whiten_dim: int = 256
    # s > 0 (with "whiten"): each component is divided by sqrt(var + s * the kept components' mean
    # var) instead of its own sd, so directions that barely move in the demonstrations are not
    # blown up to unit variance (on ridge, 512 components traded wrong zones for dropped blocks,
    # which is what amplified near-constant directions would do: results/ridge session 27)
    whiten_shrink: float = 0.0
    # K > 1 (with `freeze`): the rest of the encoder reads the frozen part's output averaged over
    # the frame and the K - 1 before it in the episode (fewer at its start), the same for every
    # tactile method. A single frame reads sort's weight ambiguously: a ridge read-out of ours'
    # whitened features gets 0.78-0.87 per frame, 0.91-0.94 over 8 frames, as the averaged net
    # force goes from 0.62-0.86 to 0.91-0.99 (results/sort-table1). A longer observation horizon
    # (`diffusion.n_obs_steps`) gives the U-Net the frames side by side instead, and the camera
    # encoder runs on each: 3-4x the training time, and no gain there.
    window: int = 1
    # with window > 1: "mean" (the window's mean alone) or "frame+mean" (the frame's own output
    # beside it, with `feature_norm=whiten`): the mean lags a change by up to K frames, the
    # frame does not, so the grasp can still be timed by the contact's onset
    window_input: WindowInput = "mean"
    # Table III trained, not only evaluated, without one kind of touch information: "force"
    # (every raw force zeroed) or "spatial" (the sensors held at each episode's first frame's
    # joints, `obs_encoder.freeze_pose`), in the training frames and in every rollout alike. The
    # bench's evaluation-time ablations change the inputs of a policy trained on both and take
    # them out of its training range: on ridge and open_box the hand then never lifts
    # (results/ridge session 25), which measures the breakage, not the information.
    ablation: Optional[TactileAblation] = None
    # K > 0: each frame also carries the hand's net force and torque averaged over the last K
    # frames (policy/net_force_input.py); 0: the encoder alone (the published policy)
    net_force_frames: int = 0
    # the normalised net-force input is multiplied by this (on sort a policy ignored it at 1
    # and read it at 8: results/sort-net-force)
    net_force_gain: float = 1.0
    # which of net_force_input.NAMES the policy reads (the six palm-frame ones by default;
    # 'load.z' is the world-frame vertical load of the pads in contact, what sort's weight
    # decision needs: results/sort-load)
    net_force_components: tuple = NET_FORCE_DEFAULT


@dataclass
class TrainConfig:
    batch_size: int = 64
    num_steps: int = 2000
    lr: float = 1e-4
    betas: tuple = (0.95, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    lr_scheduler: LRSchedule = "cosine"
    lr_warmup_steps: int = 500
    ema: bool = True
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_max_decay: float = 0.9999
    ema_update_after_step: int = 0
    grad_clip: Optional[float] = None
    # > 0: an auxiliary head regresses the (normalised) action chunk from the observation
    # features by MSE, added to the diffusion loss at this weight. The diffusion loss pays
    # little for choosing between two modes (at high noise the condition hardly matters, at
    # low noise the noisy chunk gives the mode away), so a cue that picks the mode, such as the
    # touch on ridge, is learnt slowly; the regression pays for it at every step. The head is
    # not used to act.
    action_regression: float = 0.0
    seed: int = 42
    num_workers: int = 0
    checkpoint_every: int = 500
    log_every: int = 10
    threads: int = 2
    device: str = "auto"  # "auto" (this process's CUDA device where torch sees one), "cpu", "cuda", "cuda:N"
    # the camera encoder's forward and backward under bfloat16 autocast while training ("auto":
    # where the device computes bf16 natively: AVX512-BF16 or AMX, a CUDA device with bf16).
    # Only the camera: it is ~70 % of DP's CPU step and runs 1.9x faster in bf16 on an
    # AVX512-BF16 EPYC, where autocast over the whole model gained 1.13x (the U-Net's small
    # 1-D convolutions lose what the camera gains). Rollouts compute in float32 either way.
    camera_precision: CameraPrecision = "fp32"


@dataclass
class PolicyConfig:
    #: options of earlier versions whose results closed them (`config_overrides.Retired`)
    RETIRED: ClassVar[dict] = {
        "train.keyframe_boost": config_overrides.Retired(0.0, "results/sort-budget/README.md"),
        "train.proprio_noise": config_overrides.Retired(0.0, "results/sort-clock/README.md"),
        "train.feature_dropout": config_overrides.Retired(0.0, "results/sort-decision/README.md"),
        "tactile.frame": config_overrides.Retired("hand", "results/sort-frame/README.md"),
    }
    method: str = "ours"
    # the name in PRESETS the config started from (`tacdex train --preset`), so that a run's
    # config.json says it; a record only: setting it changes no other key. None: none (the
    # bench, whose bench_config.json records its scale's settings, or a run from before it)
    preset: Optional[Preset] = None
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    unet: UnetConfig = field(default_factory=UnetConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)
    tactile: TactileConfig = field(default_factory=TactileConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    # the hand (shipped name or description path): its joint count sizes proprio_dim and
    # action_dim (None: 7 + its joints), its taxels and feature columns the tactile encoder
    hand: str = DEFAULT_HAND
    proprio_dim: Optional[int] = None
    action_dim: Optional[int] = None
    use_proprio: bool = True
    # privileged simulator state (the task's `privileged()` vector, e.g. object pose and the
    # hidden variable): the "privileged" baseline row; 0 for every real method, -1 for "the
    # width of the data's privileged state" (resolved when training starts)
    privileged_dim: int = 0
    # the episode clock (policy/clock_input.py): each frame also carries the control step since
    # the episode started, clipped here; 0: off, -1: at the longest demonstration (resolved when
    # training starts). Pauses in the demonstrations (sort's weighing) need it
    clock_steps: int = 0
    # the observation inputs the policy reads, by name, in the order of their features
    # (policy/inputs.py: image, tactile, proprio, privileged, net_force, clock, and any input
    # registered there). None: those the settings above turn on (vision.backbone,
    # tactile.encoder, proprio always, privileged_dim, tactile.net_force_frames, clock_steps),
    # as in configs saved before it; training writes that list into config.json. A built-in
    # input is listed exactly where its setting turns it on; a registered one with no setting
    # of its own is read where it is listed
    inputs: Optional[tuple] = None
    # the control rate (Hz) of the demonstrations it was trained on (their logs' control_hz, else
    # their timeline's spacing), filled when training starts; 0: unknown (data without stamps, or
    # a policy trained before it was recorded). `tacdex deploy` refuses another --hz
    control_hz: float = 0.0

    def __post_init__(self) -> None:
        self.resolve_hand()

    def resolve_hand(self) -> None:
        """Fill the fields sized by `hand`: proprio_dim and action_dim left None (or still at
        the value derived for a previous hand: overrides set `hand` after construction) become
        7 + its joints; and since methods.build_tactile_encoder builds from
        tactile.encoder_cfg alone, a hand-sized encoder for a hand other than the default gets
        it there (a copy: configs made with `replace` never share a changed dict; the default
        hand's configs stay as they were saved). `validate` calls this again."""
        derived = getattr(self, "_derived", None)  # (hand, width) of the last derivation
        if derived is not None and derived[0] == self.hand and None not in (self.proprio_dim, self.action_dim):
            return
        width = arm_hand_dim(self.hand)
        for name in ("proprio_dim", "action_dim"):
            if getattr(self, name) is None or (derived is not None and getattr(self, name) == derived[1]):
                setattr(self, name, width)
        t = self.tactile
        injected = t.encoder_cfg.get("hand")
        if t.encoder in HAND_SIZED_ENCODERS and injected != self.hand and (injected is None or derived and injected == derived[0]):
            encoder_cfg = {k: v for k, v in t.encoder_cfg.items() if k != "hand"}
            if self.hand != DEFAULT_HAND:
                encoder_cfg["hand"] = self.hand
            self.tactile = dataclasses.replace(t, encoder_cfg=encoder_cfg)
        self._derived = (self.hand, width)

    # -- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict:
        return config_overrides.to_plain(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyConfig":
        return config_overrides.from_dict(cls, d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def replace(self, **kw) -> "PolicyConfig":
        return dataclasses.replace(self, **kw)

    def validate(self) -> None:
        self.resolve_hand()
        if self.tactile.encoder_cfg.get("hand", self.hand) != self.hand:
            raise ValueError(f"tactile.encoder_cfg.hand={self.tactile.encoder_cfg['hand']!r} is not the policy's "
                             f"hand={self.hand!r}: set `hand` alone (the encoder follows it)")
        from ..runtime import LR_SCHEDULES

        d = self.diffusion
        if self.preset is not None and self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {', '.join(PRESETS)} (or none), got {self.preset!r}")
        if d.prediction_type not in get_args(PredictionType):
            raise ValueError(f"diffusion.prediction_type must be one of {', '.join(get_args(PredictionType))}, got {d.prediction_type!r}")
        if self.train.lr_scheduler not in LR_SCHEDULES:
            raise ValueError(f"train.lr_scheduler must be one of {', '.join(LR_SCHEDULES)}, got {self.train.lr_scheduler!r}")
        if d.n_obs_steps < 1 or d.n_action_steps < 1:
            raise ValueError("diffusion.n_obs_steps and diffusion.n_action_steps must be >= 1")
        if d.n_obs_steps - 1 + d.n_action_steps > d.horizon:
            raise ValueError(
                f"diffusion.horizon={d.horizon} is too short for n_obs_steps={d.n_obs_steps} "
                f"and n_action_steps={d.n_action_steps}: need horizon >= n_obs_steps - 1 + n_action_steps"
            )
        n_down = len(self.unet.down_dims) - 1
        if d.horizon % (2 ** n_down) != 0:
            raise ValueError(
                f"diffusion.horizon={d.horizon} must be divisible by 2**{n_down} "
                f"(len(unet.down_dims)-1 downsamplings)"
            )
        for w in self.unet.down_dims:
            if w % self.unet.n_groups:
                raise ValueError(f"unet.down_dims entry {w} is not divisible by unet.n_groups={self.unet.n_groups}")
        v = self.vision
        if v.backbone not in get_args(Backbone):
            raise ValueError(f"vision.backbone must be 'resnet', 'dinov2' or 'none', got {v.backbone!r}")
        if v.crop_size[0] > v.image_size[0] or v.crop_size[1] > v.image_size[1]:
            raise ValueError(f"vision.crop_size {tuple(v.crop_size)} is larger than vision.image_size {tuple(v.image_size)}")
        if v.pool not in get_args(Pool):
            raise ValueError(f"vision.pool must be 'avg' or 'spatial_softmax', got {v.pool!r}")
        bad = [c for c in self.tactile.net_force_components if c not in NET_FORCE_NAMES]
        if bad or not self.tactile.net_force_components or len(set(self.tactile.net_force_components)) != len(self.tactile.net_force_components):
            raise ValueError(f"tactile.net_force_components must be distinct names among {NET_FORCE_NAMES}, got "
                             f"{tuple(self.tactile.net_force_components)}")
        if self.train.camera_precision not in get_args(CameraPrecision):
            raise ValueError(f"train.camera_precision must be one of {', '.join(get_args(CameraPrecision))}, "
                             f"got {self.train.camera_precision!r}")
        if self.train.action_regression < 0:
            raise ValueError(f"train.action_regression must be >= 0 (0: off), got {self.train.action_regression}")
        if self.tactile.pretraining_variant not in (None, *get_args(PretrainingObjective)):
            raise ValueError(f"tactile.pretraining_variant must be one of {', '.join(get_args(PretrainingObjective))} (or none), "
                             f"got {self.tactile.pretraining_variant!r}")
        if self.tactile.feature_norm not in TACTILE_FEATURE_NORMS:
            raise ValueError(f"tactile.feature_norm must be one of {', '.join(TACTILE_FEATURE_NORMS)}, got {self.tactile.feature_norm!r}")
        if self.tactile.feature_norm in ("data", "whiten") and not self.tactile.freeze:
            raise ValueError(f"tactile.feature_norm={self.tactile.feature_norm!r} normalises the frozen part's output: it needs tactile.freeze=true")
        if self.tactile.whiten_dim < 1:
            raise ValueError(f"tactile.whiten_dim must be at least 1, got {self.tactile.whiten_dim}")
        if not self.tactile.whiten_shrink >= 0:
            raise ValueError(f"tactile.whiten_shrink must be >= 0 (0: unit variance), got {self.tactile.whiten_shrink}")
        if self.tactile.window < 1:
            raise ValueError(f"tactile.window must be >= 1 frame (1: the frame alone), got {self.tactile.window}")
        if self.tactile.window > 1 and not self.tactile.freeze:
            raise ValueError(f"tactile.window={self.tactile.window} averages the frozen part's output over frames: "
                             "it needs tactile.freeze=true")
        if self.tactile.window_input not in TACTILE_WINDOW_INPUTS:
            raise ValueError(f"tactile.window_input must be one of {', '.join(TACTILE_WINDOW_INPUTS)}, got {self.tactile.window_input!r}")
        if self.tactile.window_input == "frame+mean" and (self.tactile.window < 2 or self.tactile.feature_norm != "whiten"):
            raise ValueError("tactile.window_input='frame+mean' puts the frame beside its window's mean: it needs "
                             "tactile.window >= 2 and tactile.feature_norm=whiten")
        if self.tactile.ablation is not None:
            if self.tactile.ablation not in TACTILE_ABLATIONS:
                raise ValueError(f"tactile.ablation must be one of {', '.join(TACTILE_ABLATIONS)} (or none), got {self.tactile.ablation!r}")
            if self.tactile.encoder is None or not self.tactile.freeze:
                raise ValueError(f"tactile.ablation={self.tactile.ablation!r} is applied where the frozen encoder's features are "
                                 "computed: it needs a tactile encoder and tactile.freeze=true")
            if self.tactile.net_force_frames:
                raise ValueError(f"tactile.ablation={self.tactile.ablation!r} ablates the encoder's input, not the net-force input "
                                 "beside it: set tactile.net_force_frames=0")
        if self.tactile.net_force_frames < 0:
            raise ValueError(f"tactile.net_force_frames must be >= 0 (0: off), got {self.tactile.net_force_frames}")
        if self.clock_steps < -1:
            raise ValueError(f"clock_steps must be >= 0 (0: off; -1: the longest demonstration), got {self.clock_steps}")
        if self.privileged_dim < -1:
            raise ValueError(f"privileged_dim must be >= 0 (or -1: from the data), got {self.privileged_dim}")
        if (v.backbone == "none" and self.tactile.encoder is None and not self.use_proprio and not self.privileged_dim
                and not self.tactile.net_force_frames):
            raise ValueError("the policy has no observation at all (no vision, tactile or proprioception)")
        from .inputs import input_names

        input_names(self)  # a listed input is registered and agrees with the settings


class PolicyPatch(config_overrides.Patch):
    """PolicyConfig settings as typed (key, value) pairs, each checked against PolicyConfig's
    keys and types when the patch is built: a preset, a method's settings, a bench scale's."""

    target = PolicyConfig


#: Settings sized for a CPU (`tacdex train --preset cpu`, the bench's demo and small scales):
#: sample prediction and a small spatial-softmax vision encoder, which learn in a budget of
#: thousands of steps (docs/bench.md); "paper" keeps the published settings (a GPU's budget).
CPU_POLICY = PolicyPatch(("vision.widths", (16, 32, 64)), ("vision.pool", "spatial_softmax"), ("train.lr", 3e-4),
                         ("train.lr_warmup_steps", 50), ("train.checkpoint_every", 500), ("diffusion.prediction_type", "sample"))
PRESETS: dict[Preset, PolicyPatch] = {"paper": PolicyPatch(), "cpu": CPU_POLICY}
#: what `tacdex train` starts from unless --preset or --config says otherwise: the same on
#: every machine, so that a command gives one config whether or not torch sees a GPU
DEFAULT_PRESET = "cpu"


def apply_overrides(cfg: PolicyConfig, overrides: Iterable) -> PolicyConfig:
    """A new config with `section.field=value` (or top-level `field=value`) overrides, or
    (key, value) pairs, applied in the grammar of every command (`tacdex.config_overrides`),
    and validated."""
    new = config_overrides.apply_overrides(cfg, overrides)
    new.validate()
    return new
