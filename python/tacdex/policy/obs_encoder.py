"""Observation encoder: one frame's features, each declared input's (`inputs.py`: camera ->
vision backbone, tactile -> tactile encoder, normalised proprioception, ...) concatenated in
the inputs' order; the observation history is then flattened into the U-Net's global
condition (`model.py`).

Tactile features are made by the Rust core (`tacdex.load_hand().featurize`), the same call in
training and at inference, from raw joints and raw force counts. The evaluation-time ablations
act on that path as observation transforms (`tacdex.bench.ablations`):

- ``force``: raw forces are zeroed before featurisation;
- ``spatial``: the sensor poses are frozen at the first step of the episode: every
  pose-dependent part of the featurised dict (the "pose" columns of ``canonical`` and
  ``raw9`` in ``hand.feature_layout()``, ``sensor_pose``, ``taxel_xyz``) is replaced by its
  value at step 0 (`freeze_pose`) while the force columns keep changing.
"""
from __future__ import annotations

from typing import Mapping, Optional, Sequence

import numpy as np
import torch
from torch import nn

import tacdex_core

from .. import runtime
from ..tactile import HandLike, as_hand, hand_source
from .vision import build_vision


def pose_dependent(layout: Mapping[str, Mapping[str, slice]]) -> dict[str, slice]:
    """Featurised keys and the slices of their last axis that depend on the sensor poses,
    from ``hand.feature_layout()`` (position and rotation columns; whole pose arrays)."""
    return {"canonical": layout["canonical"]["pose"], "raw9": layout["raw9"]["pose"],
            "sensor_pose": slice(None), "taxel_xyz": slice(None)}


def freeze_pose(feats: Mapping[str, np.ndarray], ref: Mapping[str, np.ndarray],
                layout: Optional[Mapping[str, Mapping[str, slice]]] = None) -> dict[str, np.ndarray]:
    """The `spatial` ablation: pose-dependent parts of `feats` (N, ...) replaced by `ref` (1, ...);
    `layout` is the featurising hand's `feature_layout()` (default: the shipped hand's)."""
    out = dict(feats)
    for k, sl in pose_dependent(layout or default_hand().feature_layout()).items():
        if k in out and k in ref:
            a = np.array(out[k], copy=True)
            a[..., sl] = np.broadcast_to(ref[k][..., sl], a[..., sl].shape)
            out[k] = a
    return out


def ablated_arrays(arrays: Mapping[str, np.ndarray], episode_ends: Sequence[int], ablation: Optional[str]) -> dict:
    """`tactile.ablation` on training frames {joints, raw_force} of whole episodes ending at
    `episode_ends` (local to the arrays): "force" zeroes the forces; "spatial" adds
    `sensor_joints`, each frame's episode's first joints, at which the pose-dependent features
    are computed (as a rollout holds them: `inputs._TactileReader`)."""
    out = {k: arrays[k] for k in ("joints", "raw_force")}
    if ablation == "force":
        out["raw_force"] = np.zeros_like(out["raw_force"])
    elif ablation == "spatial":
        ends = np.asarray(episode_ends, dtype=np.int64)
        if len(ends) == 0 or ends[-1] != len(out["joints"]):
            raise ValueError(f"the spatial ablation needs whole episodes: episode ends {ends[-1:] if len(ends) else ends} "
                             f"against {len(out['joints'])} frames")
        starts = np.concatenate([[0], ends[:-1]])
        out["sensor_joints"] = np.asarray(out["joints"])[np.repeat(starts, np.diff(ends, prepend=0))]
    elif ablation is not None:
        raise ValueError(f"unknown tactile.ablation {ablation!r}")
    return out


def camera_autocast(precision: str, device: torch.device) -> bool:
    """Whether `train.camera_precision` runs the camera encoder in bf16 on `device`."""
    if precision == "auto":
        if device.type == "cuda":
            return torch.cuda.is_bf16_supported()
        return device.type == "cpu" and runtime.cpu_bf16_native()
    return precision == "bf16"


def default_hand():
    """The shipped hand (`tacdex.load_hand()`)."""
    return as_hand(None)


class TactileFeaturizer:
    """Joints (N, J) + raw forces (N, T, 3) -> the featurised arrays a tactile encoder reads.

    `hand` is a `tacdex_core.Hand`, a shipped hand's name or a description path (default
    the shipped hand), loaded on first use so that policies without tactile input never
    load one."""

    def __init__(self, keys: Sequence[str], hand: HandLike = None):
        self.keys = tuple(keys)
        self._source = hand if not isinstance(hand, tacdex_core.Hand) else None
        self._hand = hand if isinstance(hand, tacdex_core.Hand) else None

    @property
    def hand(self) -> tacdex_core.Hand:
        if self._hand is None:
            self._hand = as_hand(self._source)
        return self._hand

    @property
    def layout(self) -> dict:
        """The hand's `feature_layout()` for the options featurize runs with."""
        return self.hand.feature_layout()

    def __getstate__(self):  # DataLoader workers / pickling: reload the hand there
        source = self._source if self._hand is None else hand_source(self._hand)
        return {"keys": self.keys, "_source": source, "_hand": None}

    def __call__(self, joints: np.ndarray, raw_force: np.ndarray) -> dict[str, np.ndarray]:
        joints = np.ascontiguousarray(joints, dtype=np.float64)
        raw_force = np.ascontiguousarray(raw_force, dtype=np.float64)
        out: dict[str, np.ndarray] = {}
        need_feat = [k for k in self.keys if k != "tactile_image"]
        if need_feat:
            feats = self.hand.featurize(joints, raw_force)
            for k in need_feat:
                if k not in feats:
                    raise KeyError(f"tactile encoder input {k!r} is not among hand.featurize outputs {sorted(feats)}")
                out[k] = feats[k]
            for k in pose_dependent(self.layout):  # kept for the spatial ablation
                if k in feats and k not in out:
                    out[k] = feats[k]
        if "tactile_image" in self.keys:
            out["tactile_image"] = self.hand.tactile_image(raw_force)
        return out


class ObsEncoder(nn.Module):
    """Per-frame features: each of `inputs` (`inputs.policy_inputs(cfg)`) that this encoder
    has the modules for, in order ([camera | tactile | proprio | privileged | net force |
    clock | ...] for those a config turns on). It holds the camera's and the tactile
    encoder's modules (and the frozen tactile features' statistics)."""

    def __init__(self, cfg, tactile_encoder: Optional[nn.Module] = None, inputs: Sequence = ()):
        super().__init__()
        self.vision = build_vision(cfg.vision)
        self.tactile = tactile_encoder
        self.tactile_keys: tuple = tuple(getattr(tactile_encoder, "input_keys", ())) if tactile_encoder is not None else ()
        norm = cfg.tactile.feature_norm if tactile_encoder is not None else "none"
        self.tactile_norm = nn.LayerNorm(int(tactile_encoder.out_dim)) if norm == "layer" else nn.Identity()
        self.standardise_frozen = norm in ("data", "whiten")
        # what the frozen part hands on per frame: its output, or (tactile.window_input) that
        # output beside its mean over the window
        self.window = int(cfg.tactile.window) if tactile_encoder is not None else 1
        self.frame_and_mean = self.window > 1 and cfg.tactile.window_input == "frame+mean"
        width = int(tactile_encoder.frozen_dim) * (2 if self.frame_and_mean else 1) if self.standardise_frozen else 0
        if self.standardise_frozen:  # filled from the training data (train.py), kept in the weights
            self.register_buffer("frozen_mean", torch.zeros(width))
            self.register_buffer("frozen_std", torch.ones(width))
        self.whiten_dim = min(int(cfg.tactile.whiten_dim), width) if norm == "whiten" else 0
        self.whiten_shrink = float(cfg.tactile.whiten_shrink)
        self.ablation = cfg.tactile.ablation if tactile_encoder is not None else None
        self.camera_precision = cfg.train.camera_precision
        if self.whiten_dim:  # the basis from the training data (train.py); the head replaces the encoder's
            self.register_buffer("whiten_basis", torch.zeros(width, self.whiten_dim))
            self.whiten_head = nn.Linear(self.whiten_dim, int(tactile_encoder.out_dim))
        self.inputs = tuple(i for i in inputs if i.built(self))
        self.widths = {i.name: int(i.width(self)) for i in self.inputs}
        self.feature_dim = sum(self.widths.values())

    def camera_features(self, image: torch.Tensor) -> torch.Tensor:
        """The camera encoder's features, float32; in training under bf16 autocast where
        `train.camera_precision` asks for it (`camera_autocast`)."""
        if self.training and camera_autocast(self.camera_precision, image.device):
            with torch.autocast(image.device.type, dtype=torch.bfloat16):
                return self.vision(image).float()
        return self.vision(image)

    def feature_blocks(self) -> list[tuple[str, slice]]:
        """Where each input's features lie in a frame's feature vector, in `forward`'s order
        (for probes that read or swap one input's block), by the inputs' labels."""
        out, at = [], 0
        for i in self.inputs:
            w = self.widths[i.name]
            if w:
                out.append((i.label, slice(at, at + w)))
                at += w
        return out

    @property
    def head_input_dim(self) -> int:
        """The width of what the tactile head reads: `frozen_input`'s output."""
        if self.whiten_dim:
            return self.whiten_dim
        return int(self.tactile.frozen_dim) * (2 if self.frame_and_mean else 1)

    def frozen_input(self, frozen: torch.Tensor) -> torch.Tensor:
        """The frozen part's output (N, F) (or (N, 2F) beside its window's mean) as the head
        reads it: standardised and whitened by the training frames' statistics
        (`tactile.feature_norm`), unchanged otherwise."""
        if self.standardise_frozen:
            frozen = (frozen - self.frozen_mean) / self.frozen_std
        return frozen @ self.whiten_basis if self.whiten_dim else frozen

    def tactile_block(self, tactile) -> torch.Tensor:
        """The tactile encoder's features as the U-Net gets them: from {key: (N,...)}, or from
        `frozen_input`'s output (N, head_input_dim) computed beforehand (training a frozen
        encoder from its cache, a policy averaging over frames)."""
        if not isinstance(tactile, torch.Tensor):
            if self.window > 1:
                raise ValueError(f"this policy reads its frozen tactile features over {self.window} frames (tactile.window): "
                                 "pass them as a tensor, as Policy and training do, not one frame's tactile arrays")
            if not self.standardise_frozen:  # the whole encoder, which may be training
                return self.tactile_norm(self.tactile({k: tactile[k] for k in self.tactile_keys}))
            tactile = self.frozen_input(self.tactile.frozen_features({k: tactile[k] for k in self.tactile_keys}))
        return self.tactile_norm(self.whiten_head(tactile) if self.whiten_dim else self.tactile.head(tactile))

    def forward(self, values: Mapping[str, object]) -> torch.Tensor:
        """{input name: its values flattened over frames (N, ...), normalised where the
        policy normalises it (`DiffusionPolicyModel.frame_features`)} -> (N, feature_dim).
        The tactile input's value is {key: (N, ...)} or the tactile head's input
        `frozen_input` (N, head_input_dim), computed beforehand."""
        parts = []
        for i in self.inputs:
            if self.widths[i.name]:
                if values.get(i.name) is None:
                    raise ValueError(i.missing or f"this policy reads the input {i.name!r}: the observation needs it")
                parts.append(i.features(self, values[i.name]))
        return torch.cat(parts, dim=-1)
