"""The published 3DTacDex encoder checkpoint layout.

The official encoder state dict (``3dtacdex_encoder.pt``) stores, per layer
``gat_layers.{i}``: ``lin_src.weight`` and ``lin_dst.weight`` (the same tensor: the layer
shares one linear map for sources and targets), ``att_src`` / ``att_dst`` (1, H, C),
``bias`` (H*C,), ``activation.weight`` (the layer's PReLU slope), and a top-level
``activation.weight`` that the forward pass never uses. These functions convert between
that layout and :class:`~tacdex.models.gat.GATEncoder`, both ways.
"""
from __future__ import annotations

import os
import re
from typing import Mapping, Optional

import torch

from ..runstate import atomic_save
from .gat import GATEncoder


def _layer_ids(sd: Mapping[str, torch.Tensor]) -> list[int]:
    ids = sorted({int(m.group(1)) for k in sd if (m := re.match(r"gat_layers\.(\d+)\.", k))})
    if not ids or ids != list(range(len(ids))):
        raise ValueError("not an official GAT encoder state dict: expected keys gat_layers.{0,1,...}.lin_src.weight, ...")
    return ids


def official_config(sd: Mapping[str, torch.Tensor]) -> dict:
    """Architecture read from an official state dict's shapes."""
    ids = _layer_ids(sd)
    first = sd["gat_layers.0.lin_src.weight"]
    last_att = sd[f"gat_layers.{ids[-1]}.att_src"]
    att = sd["gat_layers.0.att_src"]
    last_act = f"gat_layers.{ids[-1]}.activation.weight" in sd
    return dict(in_dim=int(first.shape[1]), num_layers=len(ids), heads=int(att.shape[1]), channels=int(att.shape[2]),
                out_heads=int(last_att.shape[1]), out_channels=int(last_att.shape[2]), last_activation=last_act)


def official_to_ours(sd: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for i in _layer_ids(sd):
        p = f"gat_layers.{i}."
        src, dst = sd[p + "lin_src.weight"], sd.get(p + "lin_dst.weight")
        if dst is not None and not torch.equal(src, dst):
            raise ValueError(f"{p}lin_src and lin_dst differ; this encoder shares one linear map per layer")
        out[p + "conv.lin.weight"] = src
        out[p + "conv.att_src"] = sd[p + "att_src"]
        out[p + "conv.att_dst"] = sd[p + "att_dst"]
        out[p + "conv.bias"] = sd[p + "bias"]
        if p + "activation.weight" in sd:
            out[p + "activation.weight"] = sd[p + "activation.weight"]
    return out


def ours_to_official(encoder: GATEncoder) -> dict[str, torch.Tensor]:
    """Our encoder's parameters in the official layout (loadable by the published code)."""
    out = {}
    for i, layer in enumerate(encoder.gat_layers):
        p = f"gat_layers.{i}."
        w = layer.conv.lin.weight.detach().cpu().clone()
        out[p + "att_src"] = layer.conv.att_src.detach().cpu().clone()
        out[p + "att_dst"] = layer.conv.att_dst.detach().cpu().clone()
        out[p + "bias"] = layer.conv.bias.detach().cpu().clone()
        if layer.activation is not None:
            out[p + "activation.weight"] = layer.activation.weight.detach().cpu().clone()
        out[p + "lin_src.weight"] = w
        out[p + "lin_dst.weight"] = w
    out["activation.weight"] = torch.full((1,), 0.25)  # present (unused) in the published layout
    return out


def save_official(encoder: GATEncoder, path: str | os.PathLike) -> None:
    """Write ``encoder`` as an official-layout state dict, atomically."""
    atomic_save(ours_to_official(encoder), path)


def load_official_encoder(path: str | os.PathLike, edge_index: Optional[torch.Tensor] = None,
                          backend: str = "dense", map_location: str | torch.device = "cpu") -> GATEncoder:
    """Load the published encoder checkpoint into a :class:`GATEncoder`.

    Returns a module in eval mode: ``forward(canonical (B, 120, 12) float32) -> (B, 120, 128)``
    over the published graph (the shipped hand's 4-neighbour graph with self-loops, from
    ``tacdex_core``, unless ``edge_index`` is given)."""
    sd = torch.load(os.fspath(path), map_location=map_location, weights_only=True)
    if not isinstance(sd, Mapping):
        raise ValueError(f"{path}: expected a state dict, got {type(sd).__name__}")
    cfg = official_config(sd)
    enc = GATEncoder(edge_index=edge_index, backend=backend, **cfg)
    enc.load_state_dict(official_to_ours(sd), strict=True)
    return enc.eval()
