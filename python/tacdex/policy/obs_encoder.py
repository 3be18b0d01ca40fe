"""Observation encoder: image -> vision backbone, tactile -> tactile encoder, proprioception ->
normalised [arm pose 7 | hand joints] vector; per-frame features concatenated, then the
observation history flattened into the U-Net's global condition.

Tactile features are made by the Rust core (`tacdex.load_hand().featurize`), the same call in
training and at inference, from raw joints and raw force counts. The evaluation-time ablations
act on that path:

- ``force``: raw forces are zeroed before featurisation;
- ``spatial``: the sensor poses are frozen at the first step of the episode: every
  pose-dependent part of the featurised dict (the "pose" columns of ``canonical`` and
  ``raw9`` in ``hand.feature_layout()``, ``sensor_pose``, ``taxel_xyz``) is replaced by its
  value at step 0 while the force columns keep changing.
"""
from __future__ import annotations

from typing import Mapping, Optional, Sequence

import numpy as np
import torch
from torch import nn

import tacdex_core

from ..tactile import HandLike, as_hand, hand_source
from . import net_force_input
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
    """Per-frame features: [vision | tactile | normalised proprio | privileged | net force | clock]."""

    def __init__(self, cfg, tactile_encoder: Optional[nn.Module] = None):
        super().__init__()
        self.vision = build_vision(cfg.vision)
        self.tactile = tactile_encoder
        self.use_proprio = cfg.use_proprio
        self.proprio_dim = cfg.proprio_dim if cfg.use_proprio else 0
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
        if self.whiten_dim:  # the basis from the training data (train.py); the head replaces the encoder's
            self.register_buffer("whiten_basis", torch.zeros(width, self.whiten_dim))
            self.whiten_head = nn.Linear(self.whiten_dim, int(tactile_encoder.out_dim))
        self.privileged_dim = int(cfg.privileged_dim)
        # the components of the net-force input the policy reads (the normaliser keeps all six)
        self.net_force_index = [net_force_input.NAMES.index(c) for c in cfg.tactile.net_force_components]
        self.net_force_dim = len(self.net_force_index) if cfg.tactile.net_force_frames else 0
        self.clock_dim = 1 if cfg.clock_steps else 0
        self.feature_dim = (
            (self.vision.out_dim if self.vision is not None else 0)
            + (int(tactile_encoder.out_dim) if tactile_encoder is not None else 0)
            + self.proprio_dim + self.privileged_dim + self.net_force_dim + self.clock_dim
        )

    def feature_blocks(self) -> list[tuple[str, slice]]:
        """Where each input's features lie in a frame's feature vector, in `forward`'s order
        (for probes that read or swap one input's block)."""
        widths = [("camera", self.vision.out_dim if self.vision is not None else 0),
                  ("tactile encoder", int(self.tactile.out_dim) if self.tactile is not None else 0),
                  ("proprio", self.proprio_dim), ("privileged", self.privileged_dim),
                  ("net force", self.net_force_dim), ("clock", self.clock_dim)]
        out, at = [], 0
        for name, w in widths:
            if w:
                out.append((name, slice(at, at + int(w))))
                at += int(w)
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

    def forward(self, image: Optional[torch.Tensor], tactile: Optional[Mapping[str, torch.Tensor]], proprio_n: Optional[torch.Tensor],
                privileged_n: Optional[torch.Tensor] = None, net_force_n: Optional[torch.Tensor] = None,
                clock_n: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Inputs flattened over frames: image (N,3,H,W), tactile {key: (N,...)} (or the tactile
        head's input `frozen_input` (N, head_input_dim), computed beforehand), proprio_n (N,proprio_dim),
        privileged_n (N,P), net_force_n (N,6) and clock_n (N,1) already normalised. Returns (N, feature_dim)."""
        parts = []
        if self.vision is not None:
            if image is None:
                raise ValueError("this policy has a vision backbone: the observation needs an 'image'")
            parts.append(self.vision(image))
        if self.tactile is not None:
            if tactile is None:
                raise ValueError("this policy has a tactile encoder: the observation needs tactile input")
            parts.append(self.tactile_block(tactile))
        if self.use_proprio:
            parts.append(proprio_n)
        if self.privileged_dim:
            parts.append(privileged_n)
        if self.net_force_dim:
            parts.append(net_force_n)
        if self.clock_dim:
            parts.append(clock_n)
        return torch.cat(parts, dim=-1)
