"""Tactile encoders: the 3DTacDex GAT encoder, the baselines', and the official checkpoint.

The one interface downstream code uses::

    enc = build_tactile_encoder("ours")          # or "gnn", "hato", "tdex", "no_cr"
    enc.input_keys                               # featurize keys it reads, e.g. ("canonical",)
    feats = enc(tac)                             # tac: dict of (B, ...) float32 tensors -> (B, enc.out_dim)
    load_pretrained(enc, "runs/pre/best.pt")     # init from a `tacdex pretrain` checkpoint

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
=========  =======================================================  ==================  =======

GAT encoders also expose ``node_embeddings(tac) -> (B, T, 128)`` and the node encoder
itself as ``.gat`` (a :class:`GATEncoder`).
"""
from __future__ import annotations

import os
from typing import Mapping

import torch

from .encoders import (GAT_FEATURES, GATTactileEncoder, HATOEncoder, TactileEncoder, TDexEncoder, gat_feature_dim,
                       gat_node_features)
from .gat import BlockGraph, GATEncoder, GATLayer, batch_edge_index, canonical_width, hand_edge_index
from .official import load_official_encoder, official_to_ours, ours_to_official, save_official

ENCODER_NAMES = ("ours", "gnn", "hato", "tdex", "no_cr")

__all__ = [
    "ENCODER_NAMES", "TactileEncoder", "GATTactileEncoder", "HATOEncoder", "TDexEncoder", "GATEncoder", "GATLayer",
    "BlockGraph", "build_tactile_encoder", "load_pretrained", "load_official_encoder", "save_official",
    "official_to_ours", "ours_to_official", "hand_edge_index", "batch_edge_index", "gat_node_features",
    "GAT_FEATURES", "gat_feature_dim", "canonical_width",
]


def build_tactile_encoder(name: str, **cfg) -> TactileEncoder:
    """Build a tactile encoder by name (see the module docstring).

    GAT encoders ("ours", "gnn", "no_cr") take ``proj_dim`` (512; 0 = no projection),
    ``readout`` ("flatten" | "sensor_mean"), ``num_layers`` (3), ``heads`` (4), ``channels`` (32), ``edge_index`` (default: the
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
    else:
        raise ValueError(f"unknown tactile encoder {name!r}; choose from {list(ENCODER_NAMES)}")
    if pretrained:
        load_pretrained(enc, pretrained)
    return enc


def _is_official(sd: Mapping) -> bool:
    return any(k.endswith("lin_src.weight") for k in sd)


def load_pretrained(encoder: torch.nn.Module, ckpt_path: str | os.PathLike) -> torch.nn.Module:
    """Initialise ``encoder`` from a checkpoint and return it.

    Accepted files: a ``tacdex pretrain`` checkpoint (``best.pt`` / ``last.pt``: the GAT node
    encoder, or the T-DEX CNN from ``tacdex pretrain --method byol``), an official-layout
    encoder state dict (``3dtacdex_encoder.pt``), or a plain ``GATEncoder`` state dict. For
    a GAT encoder only the node encoder is loaded (the projection stays as initialised)."""
    obj = torch.load(os.fspath(ckpt_path), map_location="cpu", weights_only=False)
    if not isinstance(obj, Mapping):
        raise ValueError(f"{ckpt_path}: expected a checkpoint dict, got {type(obj).__name__}")
    if "encoder" in obj and isinstance(obj["encoder"], Mapping):
        sd, feature = obj["encoder"], obj.get("feature")
    else:
        sd, feature = obj, None
    if isinstance(encoder, TDexEncoder):
        try:
            encoder.load_state_dict(sd, strict=True)
        except RuntimeError as err:
            raise ValueError(f"{ckpt_path}: not a T-DEX encoder checkpoint ({err})") from None
        return encoder
    target = encoder.gat if isinstance(encoder, GATTactileEncoder) else encoder
    if not isinstance(target, GATEncoder):
        raise TypeError(f"load_pretrained supports GAT and T-DEX encoders, got {type(encoder).__name__}")
    if isinstance(encoder, GATTactileEncoder) and feature is not None and feature != encoder.feature:
        raise ValueError(f"{ckpt_path} was pretrained on {feature!r} features; this encoder reads {encoder.feature!r}")
    if _is_official(sd):
        sd = official_to_ours(sd)
    try:
        target.load_state_dict(sd, strict=True)
    except RuntimeError as err:
        raise ValueError(f"{ckpt_path}: checkpoint does not fit this GAT encoder ({err})") from None
    return encoder
