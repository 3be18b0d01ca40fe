"""Tactile encoders: the 3DTacDex GAT encoder, the baselines', and the official checkpoint.

The one interface downstream code uses::

    enc = build_tactile_encoder("ours")          # or "gnn", "hato", "tdex", "no_cr"
    enc.input_keys                               # featurize keys it reads, e.g. ("canonical",)
    feats = enc(tac)                             # tac: dict of (B, ...) float32 tensors -> (B, enc.out_dim)
    load_pretrained(enc, "runs/pre/encoder")     # init from a `tacdex pretrain` run's encoder

    official = load_official_encoder("3dtacdex_encoder.pt")   # LEAP: (B,120,12) -> (B,120,128)

Encoders (T taxels of the hand: `hand.num_taxels`, 120 for the shipped LEAP hand):

=========  =======================================================  ==================  =======
name       what                                                     input_keys          out_dim
=========  =======================================================  ==================  =======
ours       GAT on the canonical 12-D features, Linear(T*128, 512)    canonical           512
gnn        GAT on the raw 9-D features, same projection              raw9                512
no_cr      GAT on 12-D with raw taxel positions for canonical xyz    canonical,taxel_xyz 512
hato       MLP [256, 64] ELU on the flattened forces                 flat_force          64
tdex       small CNN on the whole-hand tactile image                 tactile_image       128
moments    no encoder: each pad's contact moments, Linear(S*10, 512) canonical,taxel_xyz 512
=========  =======================================================  ==================  =======

``moments`` is a hand-computed touch input (the `dp-moments` row), not a learned encoder.

GAT encoders also expose ``node_embeddings(tac) -> (B, T, 128)`` and the node encoder
itself as ``.gat`` (a :class:`GATEncoder`).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Optional

import torch

from .. import runstate
from ..errors import InputError, MissingInputError
from .encoders import (GAT_FEATURES, ContactMomentsEncoder, GATTactileEncoder, HATOEncoder, TactileEncoder, TDexEncoder,
                       gat_feature_dim, gat_node_features)
from .gat import BlockGraph, GATEncoder, GATLayer, batch_edge_index, canonical_width, hand_edge_index
from .official import load_official_encoder, official_to_ours, ours_to_official, save_official

ENCODER_NAMES = ("ours", "gnn", "hato", "tdex", "no_cr", "moments")

__all__ = [
    "ENCODER_NAMES", "TactileEncoder", "GATTactileEncoder", "HATOEncoder", "TDexEncoder", "GATEncoder", "GATLayer",
    "BlockGraph", "build_tactile_encoder", "load_pretrained", "save_encoder", "ENCODER_DIR", "ENCODER_FORMAT",
    "load_official_encoder", "save_official",
    "official_to_ours", "ours_to_official", "hand_edge_index", "batch_edge_index", "gat_node_features",
    "GAT_FEATURES", "gat_feature_dim", "canonical_width",
]


def build_tactile_encoder(name: str, **cfg) -> TactileEncoder:
    """Build a tactile encoder by name (see the module docstring).

    GAT encoders ("ours", "gnn", "no_cr") take ``proj_dim`` (512; 0 = no projection),
    ``readout`` ("flatten" | "sensor_mean" | "sensor_max" | "contact_moments"), ``num_layers`` (3), ``heads`` (4), ``channels`` (32), ``edge_index`` (default: the
    shipped hand's graph), ``backend`` ("dense" | "pyg") and ``pretrained`` (a checkpoint
    path loaded with :func:`load_pretrained`). "hato" takes ``hidden`` ((256, 64)),
    "tdex" takes ``channels``, ``out_dim`` (128), ``weights_path`` and ``pretrained``.
    ``hand`` (a Hand, name or description path; default the shipped hand) sizes the GAT
    and HATO encoders; the T-DEX CNN takes any image size and ignores it.
    """
    pretrained = cfg.pop("pretrained", None)
    hand = cfg.pop("hand", None)
    if name == "ours":
        enc: TactileEncoder = GATTactileEncoder(feature="canonical", name="ours", hand=hand, **cfg)
    elif name == "gnn":
        enc = GATTactileEncoder(feature="raw9", name="gnn", hand=hand, **cfg)
    elif name == "no_cr":
        enc = GATTactileEncoder(feature="no_cr", name="no_cr", hand=hand, **cfg)
    elif name == "hato":
        enc = HATOEncoder(hand=hand, **cfg)
    elif name == "tdex":
        enc = TDexEncoder(**cfg)
    elif name == "moments":
        enc = ContactMomentsEncoder(hand=hand, **cfg)
    else:
        raise ValueError(f"unknown tactile encoder {name!r}; choose from {list(ENCODER_NAMES)}")
    if pretrained:
        load_pretrained(enc, pretrained)
    return enc


def _is_official(sd: Mapping) -> bool:
    return any(k.endswith("lin_src.weight") for k in sd)


#: the encoder directory `tacdex pretrain` writes as OUT/encoder (`save_encoder`)
ENCODER_DIR = "encoder"
ENCODER_FORMAT = "tacdex.encoder/1"


def save_encoder(encoder: torch.nn.Module, path: str | os.PathLike, feature: Optional[str], step: int,
                 pretraining: Mapping) -> None:
    """A pretrained encoder (the GAT node encoder, or the T-DEX CNN) as `load_pretrained`
    reads it: model.safetensors beside config.json (the features it reads, the step, the
    pretraining's config), LeRobot's layout, which holds no code."""
    config = {"feature": feature, "step": step, "pretraining": dict(pretraining)}
    runstate.save_model_dir(path, encoder, ENCODER_FORMAT, config)


def _encoder_dir(path: Path) -> Optional[Path]:
    """The encoder directory `path` names (it, its model.safetensors, or the run directory
    holding it), or None for a .pt file."""
    if path.name == runstate.MODEL_FILE and path.is_file():
        return path.parent
    if path.is_dir():
        inner = path / ENCODER_DIR
        return inner if inner.is_dir() and not (path / runstate.MODEL_FILE).exists() else path
    return None


def load_pretrained(encoder: torch.nn.Module, ckpt_path: str | os.PathLike) -> torch.nn.Module:
    """Initialise ``encoder`` from a pretrained encoder and return it.

    Accepted: the encoder directory of a ``tacdex pretrain`` run (``OUT/encoder``: its
    model.safetensors beside config.json), that model.safetensors, or the run directory
    ``OUT``; or a .pt file: a ``tacdex pretrain`` checkpoint (``best.pt`` / ``last.pt``: the GAT
    node encoder, or the T-DEX CNN from ``tacdex pretrain --method byol``), an official-layout
    encoder state dict (``3dtacdex_encoder.pt``), or a plain ``GATEncoder`` state dict, read with
    weights_only=True (nothing in the file runs; anything but tensors and plain values is
    refused). For a GAT encoder only the node encoder is loaded (the projection stays as
    initialised)."""
    path = Path(ckpt_path)
    enc_dir = _encoder_dir(path)
    sd: Optional[Mapping] = None
    if enc_dir is not None:
        feature = runstate.read_model_dir(enc_dir, ENCODER_FORMAT)[0].get("feature")
    else:
        if not path.exists():
            raise MissingInputError(f"no encoder checkpoint {path}")
        obj = runstate.load_torch_file(path, "encoder checkpoint")
        if not isinstance(obj, Mapping):
            raise InputError(f"{ckpt_path}: expected a checkpoint dict, got {type(obj).__name__}")
        if "encoder" in obj and isinstance(obj["encoder"], Mapping):
            sd, feature = obj["encoder"], obj.get("feature")
        else:
            sd, feature = obj, None
    if isinstance(encoder, TDexEncoder):
        target: torch.nn.Module = encoder
    else:
        target = encoder.gat if isinstance(encoder, GATTactileEncoder) else encoder
        if not isinstance(target, GATEncoder):
            raise TypeError(f"load_pretrained supports GAT and T-DEX encoders, got {type(encoder).__name__}")
        if isinstance(encoder, GATTactileEncoder) and feature is not None and feature != encoder.feature:
            raise ValueError(f"{ckpt_path} was pretrained on {feature!r} features; this encoder reads {encoder.feature!r}")
    if sd is None:
        runstate.load_model_weights(target, enc_dir)
        return encoder
    if not isinstance(encoder, TDexEncoder) and _is_official(sd):
        sd = official_to_ours(sd)
    try:
        target.load_state_dict(sd, strict=True)
    except RuntimeError as err:
        problem = ("not a T-DEX encoder checkpoint" if isinstance(encoder, TDexEncoder)
                   else "checkpoint does not fit this GAT encoder")
        raise ValueError(f"{ckpt_path}: {problem} ({err})") from None
    return encoder
