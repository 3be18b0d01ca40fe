"""The GAT tactile encoder (3DTacDex): graph attention over the hand's taxel graph.

Published architecture: 3 layers, 4 heads x 32 channels concatenated (128), PReLU after
every layer (the last one included), no dropout, no residual, no norm. Each layer is a
standard GAT layer: one shared linear map for source and target nodes, per-head attention
vectors ``att_src`` / ``att_dst``, LeakyReLU(0.2) logits, softmax over a node's incoming
edges (the graph carries its own self-loops), sum of messages, concatenated heads, bias,
then the activation.

Two ways to run the same parameters:

* ``backend="dense"`` (default, the fast path): the hand graph never changes, so the
  attention is computed densely inside fixed blocks of nodes (the official graph has no
  edges between sensors, so the blocks are the 8 sensors of 15 taxels) with a precomputed
  additive mask. No graph collation, no scatter; a batch is a (B, 120, F) tensor.
* ``backend="pyg"``: ``torch_geometric.nn.GATConv`` on a batched edge index, the general
  message-passing path (any graph, including PyG ``Batch`` objects).

``tests/test_models_gat.py`` checks that the two agree.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

NUM_TAXELS = 120


def hand_edge_index(kind: str = "four", self_loops: bool = True, hand=None) -> torch.Tensor:
    """The hand's taxel graph from ``tacdex_core`` as a (2, E) int64 tensor (row 0 source,
    row 1 target, PyG convention)."""
    if hand is None:
        try:
            import tacdex
            hand = tacdex.load_hand()
        except ImportError as err:  # pragma: no cover - depends on the build
            raise ImportError(
                "the hand graph comes from the Rust extension tacdex_core; build it with "
                "`maturin develop --release` or pass edge_index= explicitly"
            ) from err
    ei = hand.edge_index(kind=kind, self_loops=self_loops)
    return torch.as_tensor(ei, dtype=torch.long)


def batch_edge_index(edge_index: torch.Tensor, batch: int, num_nodes: int) -> torch.Tensor:
    """Repeat a one-graph edge index for ``batch`` graphs, offsetting node ids by
    ``num_nodes`` per graph (the layout of a PyG ``Batch`` of identical graphs)."""
    offs = torch.arange(batch, device=edge_index.device).repeat_interleave(edge_index.shape[1]) * num_nodes
    return edge_index.repeat(1, batch) + offs


class BlockGraph:
    """A fixed graph laid out for dense attention: nodes split into ``G`` contiguous blocks
    of ``S`` nodes with no edge between blocks (the smallest such block size is chosen;
    G = 1 is plain dense attention), and an additive logit bias (G, S, S): log of the edge
    multiplicity where j -> i is an edge, -inf elsewhere (so duplicate edges weigh as
    they do in message passing)."""

    def __init__(self, edge_index: torch.Tensor, num_nodes: int):
        ei = torch.as_tensor(edge_index, dtype=torch.long).cpu()
        if ei.dim() != 2 or ei.shape[0] != 2:
            raise ValueError(f"edge_index must have shape (2, E), got {tuple(ei.shape)}")
        if ei.numel() and (int(ei.min()) < 0 or int(ei.max()) >= num_nodes):
            raise ValueError(f"edge_index has node ids outside [0, {num_nodes})")
        src, dst = ei[0], ei[1]
        size = num_nodes
        for s in range(1, num_nodes + 1):
            if num_nodes % s == 0 and bool(((src // s) == (dst // s)).all()):
                size = s
                break
        self.num_nodes = num_nodes
        self.block = size
        self.groups = num_nodes // size
        count = torch.zeros(self.groups, size, size, dtype=torch.float64)
        g = dst // size
        count.index_put_((g, dst % size, src % size), torch.ones(len(src), dtype=torch.float64), accumulate=True)
        bias = torch.where(count > 0, count.log(), torch.full_like(count, -math.inf))
        # a node with no incoming edge gets no message (as in message passing): give its
        # row finite logits and zero its weights afterwards
        self.has_in = (count.sum(-1) > 0)  # (G, S)
        bias[~self.has_in] = 0.0
        self.all_have_in = bool(self.has_in.all())
        # the dense kernels (softmax over the last dim above all) vectorise only when the
        # block is a multiple of 8 wide: pad each block with inert nodes (a self-loop
        # each, no edge to or from a real node); outputs at pad nodes are dropped
        self.padded = -(-size // 8) * 8
        pad = self.padded - size
        if pad:
            full = torch.full((self.groups, self.padded, self.padded), -math.inf, dtype=torch.float64)
            full[:, :size, :size] = bias
            ar = torch.arange(size, self.padded)
            full[:, ar, ar] = 0.0
            bias = full
            self.has_in = torch.cat([self.has_in, torch.ones(self.groups, pad, dtype=torch.bool)], 1)
        self.bias = bias.to(torch.float32)


class GATLayer(nn.Module):
    """One GAT layer. Holds a ``torch_geometric.nn.GATConv`` (so the PyG path is PyG's own
    code) and a dense block implementation over the same parameters."""

    def __init__(self, in_dim: int, channels: int, heads: int, activation: bool = True,
                 negative_slope: float = 0.2):
        super().__init__()
        from torch_geometric.nn import GATConv

        self.heads, self.channels = heads, channels
        self.negative_slope = negative_slope
        self.conv = GATConv(in_dim, channels, heads=heads, concat=True, negative_slope=negative_slope,
                            dropout=0.0, add_self_loops=False, bias=True)
        self.activation = nn.PReLU() if activation else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # the published initialisation: Xavier normal (gain 1.414) for the linear map and the
        # attention vectors, zero bias, PReLU slope 0.25
        nn.init.xavier_normal_(self.conv.lin.weight, gain=1.414)
        nn.init.xavier_normal_(self.conv.att_src, gain=1.414)
        nn.init.xavier_normal_(self.conv.att_dst, gain=1.414)
        nn.init.zeros_(self.conv.bias)
        if self.activation is not None:
            nn.init.constant_(self.activation.weight, 0.25)

    @property
    def out_dim(self) -> int:
        return self.heads * self.channels

    def forward_pyg(self, x: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
        out = self.conv(x, edge_index)
        return self.activation(out) if self.activation is not None else out

    def forward_dense(self, x: torch.Tensor, bias: torch.Tensor, has_in: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Dense attention inside fixed blocks of S nodes: x (*, S, F) -> (*, S, H*C).

        ``bias`` (*, S, S) (broadcastable) is the additive logit mask of the block (log edge
        multiplicity for j -> i, -inf for no edge); ``has_in`` (*, S) marks nodes with at
        least one incoming edge (None: all have)."""
        S, H, C = x.shape[-2], self.heads, self.channels
        lead = x.shape[:-2]
        w = self.conv.lin.weight  # (H*C, F)
        # the attention scores are linear in x: fold att_src / att_dst into the linear map
        # (a_src = (att_src^T W_h) x), a (2H, F) matrix, instead of reducing over the
        # (*, S, H, C) messages
        w3 = w.view(H, C, -1)
        w_att = torch.cat([(self.conv.att_src.view(H, C, 1) * w3).sum(1), (self.conv.att_dst.view(H, C, 1) * w3).sum(1)], 0)
        h = F.linear(x, w).view(*lead, S, H, C)
        a = F.linear(x, w_att).transpose(-1, -2)  # (*, 2H, S)
        a_src, a_dst = a[..., :H, :], a[..., H:, :]
        # logits[..., h, i, j] for the edge j -> i
        logits = F.leaky_relu(a_dst.unsqueeze(-1) + a_src.unsqueeze(-2), self.negative_slope) + bias.unsqueeze(-3)
        alpha = torch.softmax(logits, dim=-1)
        if has_in is not None:
            alpha = alpha * has_in.unsqueeze(-2).unsqueeze(-1).to(alpha.dtype)
        out = torch.matmul(alpha, h.transpose(-2, -3))  # (*, H, S, C)
        out = out.transpose(-2, -3).reshape(*lead, S, H * C) + self.conv.bias
        return self.activation(out) if self.activation is not None else out


class GATEncoder(nn.Module):
    """Node encoder: (B, N, in_dim) float32 -> (B, N, heads*channels) node embeddings.

    ``edge_index`` is the one-hand graph (2, E) over ``num_nodes`` nodes (default: the
    shipped hand's 4-neighbour graph with self-loops, from ``tacdex_core``)."""

    def __init__(self, in_dim: int = 12, num_layers: int = 3, heads: int = 4, channels: int = 32,
                 edge_index: Optional[torch.Tensor] = None, num_nodes: int = NUM_TAXELS,
                 backend: str = "dense", last_activation: bool = True, out_heads: Optional[int] = None,
                 out_channels: Optional[int] = None):
        super().__init__()
        if backend not in ("dense", "pyg"):
            raise ValueError(f"backend must be 'dense' or 'pyg', got {backend!r}")
        if num_layers < 1:
            raise ValueError("num_layers must be >= 1")
        if edge_index is None:
            edge_index = hand_edge_index()
        self.in_dim, self.num_nodes, self.backend = in_dim, num_nodes, backend
        self.config = dict(in_dim=in_dim, num_layers=num_layers, heads=heads, channels=channels,
                           num_nodes=num_nodes, last_activation=last_activation,
                           out_heads=out_heads, out_channels=out_channels)
        layers = []
        d = in_dim
        for i in range(num_layers):
            last = i == num_layers - 1
            h = (out_heads or heads) if last else heads
            c = (out_channels or channels) if last else channels
            layers.append(GATLayer(d, c, h, activation=(last_activation if last else True)))
            d = h * c
        self.gat_layers = nn.ModuleList(layers)
        self.out_dim = d
        self.set_graph(edge_index)

    def set_graph(self, edge_index: torch.Tensor) -> None:
        edge_index = torch.as_tensor(edge_index, dtype=torch.long)
        self.graph = BlockGraph(edge_index, self.num_nodes)
        dev = self.gat_layers[0].conv.lin.weight.device
        self.register_buffer("edge_index", edge_index.to(dev), persistent=False)
        self.register_buffer("attn_bias", self.graph.bias.to(dev), persistent=False)
        self.register_buffer("attn_has_in", self.graph.has_in.to(dev), persistent=False)
        self._batched_cache: dict = {}

    def compile_dense(self, **kwargs) -> "GATEncoder":
        """Compile each layer's dense kernel with ``torch.compile`` (inductor fuses the
        elementwise work around the matmuls). Opt-in: the first call compiles (minutes on a
        small CPU); shapes are marked dynamic so the partial re-encoding does not recompile
        for every block count."""
        kwargs.setdefault("dynamic", True)
        for layer in self.gat_layers:
            layer.forward_dense = torch.compile(layer.forward_dense, **kwargs)
        return self

    def batched_edge_index(self, batch: int) -> torch.Tensor:
        key = (batch, self.edge_index.device)
        ei = self._batched_cache.get(key)
        if ei is None:
            ei = batch_edge_index(self.edge_index, batch, self.num_nodes)
            self._batched_cache = {key: ei}
        return ei

    def forward(self, x: torch.Tensor, backend: Optional[str] = None) -> torch.Tensor:
        if x.dim() != 3 or x.shape[1] != self.num_nodes or x.shape[2] != self.in_dim:
            raise ValueError(f"expected features (B, {self.num_nodes}, {self.in_dim}), got {tuple(x.shape)}")
        backend = backend or self.backend
        if backend == "pyg":
            B = x.shape[0]
            h = x.reshape(B * self.num_nodes, self.in_dim)
            ei = self.batched_edge_index(B)
            for layer in self.gat_layers:
                h = layer.forward_pyg(h, ei)
            return h.view(B, self.num_nodes, -1)
        B = x.shape[0]
        G, S = self.graph.groups, self.graph.block
        h = self._pad(x.reshape(B, G, S, self.in_dim))
        has_in = None if self.graph.all_have_in else self.attn_has_in
        for layer in self.gat_layers:
            h = layer.forward_dense(h, self.attn_bias, has_in)
        return h[..., :S, :].reshape(B, self.num_nodes, -1)

    def _pad(self, h: torch.Tensor) -> torch.Tensor:
        pad = self.graph.padded - self.graph.block
        if not pad:
            return h
        return torch.cat([h, h.new_zeros(*h.shape[:-2], pad, h.shape[-1])], dim=-2)

    def forward_blocks(self, xb: torch.Tensor, block_ids: torch.Tensor) -> torch.Tensor:
        """Dense path on selected node blocks only: ``xb`` (K, S, F) holds K blocks (of
        possibly different graphs), ``block_ids`` (K,) says which block of the hand each
        one is (0..G-1). Blocks never exchange messages, so this equals running the full
        graph and reading those blocks. Returns (K, S, out_dim)."""
        bias = self.attn_bias[block_ids]
        has_in = None if self.graph.all_have_in else self.attn_has_in[block_ids]
        h = self._pad(xb)
        for layer in self.gat_layers:
            h = layer.forward_dense(h, bias, has_in)
        return h[..., : self.graph.block, :]

    def forward_graph(self, x: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
        """The general PyG path on any (already batched) graph: x (num_nodes_total, F)."""
        h = x
        for layer in self.gat_layers:
            h = layer.forward_pyg(h, edge_index)
        return h

    def _apply(self, fn, *args, **kwargs):  # keep the cached batched edge index on the right device
        out = super()._apply(fn, *args, **kwargs)
        self._batched_cache = {}
        return out
