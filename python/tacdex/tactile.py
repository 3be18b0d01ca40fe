"""Thin conveniences from `Hand.featurize` outputs to torch tensors and PyG graphs."""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch


def to_torch(features: Mapping[str, np.ndarray], device: str | torch.device | None = None) -> dict[str, torch.Tensor]:
    """Feature arrays as tensors. On the CPU they share memory with the numpy arrays."""
    tensors = {key: torch.from_numpy(value) for key, value in features.items()}
    if device is not None:
        tensors = {key: value.to(device) for key, value in tensors.items()}
    return tensors


def to_pyg_batch(hand, node_features: np.ndarray, graph_targets: np.ndarray | None = None, **graph_options):
    """A PyG `Batch` of B hand graphs from node features (B, T, D).

    Node ids and edge offsets come from `hand.edge_index(batch=B)` (computed in Rust), so
    no per-graph collation happens. `graph_targets` (B, ...) becomes `batch.y`."""
    from torch_geometric.data import Batch

    x = torch.from_numpy(np.ascontiguousarray(node_features, dtype=np.float32))
    if x.ndim != 3 or x.shape[1] != hand.num_taxels:
        raise ValueError(f"node_features must have shape (B, {hand.num_taxels}, D), got {tuple(x.shape)}")
    b, t, d = x.shape
    edge_index = torch.from_numpy(hand.edge_index(batch=b, **graph_options))
    batch_vector = torch.arange(b).repeat_interleave(t)
    ptr = torch.arange(b + 1) * t
    y = None if graph_targets is None else torch.from_numpy(np.ascontiguousarray(graph_targets, dtype=np.float32))
    data = Batch(x=x.reshape(b * t, d), edge_index=edge_index, batch=batch_vector, ptr=ptr, y=y)
    data._num_graphs = b
    return data
