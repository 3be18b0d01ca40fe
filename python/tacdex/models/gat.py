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
  edges between sensors, so the blocks are the sensors, e.g. LEAP's 8 of 15 taxels) with a
  precomputed additive mask. No graph collation, no scatter; a batch is a (B, T, F) tensor. By
  default all layers run in one autograd Function (``_FusedDenseGAT``) over chunks of
  blocks that stay in cache, with one GEMM per layer for messages and attention scores
  and a hand-written backward; ``encoder.fused = False`` runs ``GATLayer.forward_dense``
  layer by layer (the reference, and what ``compile_dense`` compiles).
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

from ..tactile import HandLike, as_hand

def hand_edge_index(kind: str = "four", self_loops: bool = True, hand: HandLike = None) -> torch.Tensor:
    """The hand's taxel graph from ``tacdex_core`` as a (2, E) int64 tensor (row 0 source,
    row 1 target, PyG convention); ``hand`` as :func:`tacdex.tactile.as_hand` takes it."""
    ei = as_hand(hand).edge_index(kind=kind, self_loops=self_loops)
    return torch.as_tensor(ei, dtype=torch.long)


def canonical_width(hand, rotation: str = "euler", pose: str = "sensor") -> int:
    """Width of the hand's canonical node features (its last column is the force's)."""
    return int(hand.feature_layout(rotation, pose)["canonical"]["force"].stop)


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


# ---------------------------------------------------------------------------------------
# The fused dense path: all layers of a dense encoder in one autograd Function, run over
# chunks of blocks so that each chunk's intermediates stay in cache, with a hand-written
# backward. The same function as ``GATLayer.forward_dense`` applied layer by layer (the
# reference, still used by torch.compile and the tests); equal to float rounding.

FUSED_CHUNK_ROWS = 8192  # padded node rows per chunk (512 blocks of 16): 4 MB per 128-wide activation


def _layer_params(layer: "GATLayer") -> tuple[torch.Tensor, ...]:
    """(W_cat, bias, prelu_weight or None): W_cat (H*C + 2H, F) stacks the linear map and
    the attention vectors folded into it (rows H*C.. : att_src^T W_h, then att_dst^T W_h),
    so one GEMM gives the messages and both attention scores."""
    H, C = layer.heads, layer.channels
    w = layer.conv.lin.weight
    w3 = w.view(H, C, -1)
    w_src = (layer.conv.att_src.view(H, C, 1) * w3).sum(1)
    w_dst = (layer.conv.att_dst.view(H, C, 1) * w3).sum(1)
    pa = layer.activation.weight if layer.activation is not None else None
    return torch.cat([w, w_src, w_dst], 0), layer.conv.bias, pa


def _fused_layer_fwd(x, wcat, b, pa, bias, mask, H, C, slope, save):
    """x (K, S, F) -> out (K, S, H*C); ``save``: also return what the backward needs."""
    K, S, Fd = x.shape
    HC = H * C
    hc = torch.mm(x.reshape(K * S, Fd), wcat.t())                       # (KS, HC + 2H)
    h_t = hc[:, :HC].reshape(K, S, H, C).transpose(1, 2).contiguous()   # (K, H, S, C)
    a = hc[:, HC:].reshape(K, S, 2 * H).transpose(1, 2).contiguous()    # (K, 2H, S)
    e = a[:, H:, :, None] + a[:, :H, None, :]                           # (K, H, S_dst, S_src)
    logits = F.leaky_relu(e, slope).add_(bias.unsqueeze(1))
    alpha = torch.softmax(logits, dim=-1)
    if mask is not None:
        alpha = alpha.mul_(mask.view(K, 1, S, 1).to(alpha.dtype))
    o = torch.bmm(alpha.view(K * H, S, S).to(h_t.dtype), h_t.view(K * H, S, C))
    y = torch.empty(K, S, HC, dtype=torch.result_type(o, b), device=x.device)
    torch.add(o.view(K, H, S, C).transpose(1, 2), b.view(H, C), out=y.view(K, S, H, C))
    out = torch.prelu(y, pa) if pa is not None else y
    return out, ((h_t, alpha, a, y) if save else None)


def _fused_layer_bwd(gout, x, wcat, pa, saved, H, C, slope, need_gx, acc):
    """Backward of ``_fused_layer_fwd`` for one chunk: accumulates the parameter gradients
    into ``acc`` = [g_wcat, g_b, g_pa] and returns the gradient of x (or None)."""
    h_t, alpha, a, y = saved
    K, S, Fd = x.shape
    HC = H * C
    if pa is not None:
        g_pa = (gout * y.clamp(max=0)).sum()
        acc[2] = g_pa if acc[2] is None else acc[2] + g_pa
        # leaky_relu_backward is PReLU's input gradient for a single slope; it is
        # vectorised, where torch.where / _prelu_kernel_backward run ~10x slower on CPU
        gy = torch.ops.aten.leaky_relu_backward(gout, y, float(pa), False)
    else:
        gy = gout
    g_b = gy.reshape(K * S, HC).sum(0)
    acc[1] = g_b if acc[1] is None else acc[1] + g_b
    go_t = gy.view(K, S, H, C).transpose(1, 2).contiguous().view(K * H, S, C)
    g_alpha = torch.bmm(go_t, h_t.view(K * H, S, C).to(go_t.dtype).transpose(1, 2))
    g_h = torch.bmm(alpha.view(K * H, S, S).to(go_t.dtype).transpose(1, 2), go_t)   # (KH, S, C)
    # masked rows (no incoming edge) have alpha = 0, so softmax' backward gives them 0
    g_logits = torch._softmax_backward_data(g_alpha.view(K, H, S, S).to(alpha.dtype), alpha, -1, alpha.dtype)
    e = a[:, H:, :, None] + a[:, :H, None, :]
    g_e = torch.ops.aten.leaky_relu_backward(g_logits, e, slope, False)
    g_hc = torch.empty(K, S, HC + 2 * H, dtype=g_h.dtype, device=x.device)
    g_hc[..., :HC].view(K, S, H, C).copy_(g_h.view(K, H, S, C).transpose(1, 2))
    g_hc[..., HC:HC + H].copy_(g_e.sum(-2).transpose(1, 2))   # att_src: sum over destinations
    g_hc[..., HC + H:].copy_(g_e.sum(-1).transpose(1, 2))     # att_dst: sum over sources
    g_hc = g_hc.view(K * S, HC + 2 * H)
    xf = x.reshape(K * S, Fd).to(g_hc.dtype)
    g_w = torch.mm(g_hc.t(), xf)
    acc[0] = g_w if acc[0] is None else acc[0].add_(g_w)
    return torch.mm(g_hc, wcat.to(g_hc.dtype)).view(K, S, Fd) if need_gx else None


class _FusedDenseGAT(torch.autograd.Function):
    """All layers of a dense GAT over K blocks: x (K, S, F) unpadded blocks, ``block_ids``
    (K,) the hand block of each; params: per layer (W_cat, bias, prelu weight or None)."""

    # under bf16 autocast the GAT still runs in float32: its cost is the elementwise
    # attention work, which is slower in bf16 on CPU, not its small GEMMs
    @staticmethod
    @torch.amp.custom_fwd(device_type="cpu", cast_inputs=torch.float32)
    def forward(ctx, x, block_ids, attn_bias, attn_mask, meta, *params):
        heads, channels, acts, slope, padded, chunk = meta
        L = len(heads)
        K, S, _ = x.shape
        save = ctx.needs_input_grad is not None and any(ctx.needs_input_grad)
        out_dim = heads[-1] * channels[-1]
        out = None
        saved = []
        step = max(1, chunk // padded)
        for k0 in range(0, K, step):
            k1 = min(K, k0 + step)
            ids = block_ids[k0:k1]
            h = x[k0:k1]
            if padded != S:
                h = F.pad(h, (0, 0, 0, padded - S))
            bias = attn_bias[ids]
            mask = attn_mask[ids] if attn_mask is not None else None
            chunk_saved = []
            for li in range(L):
                wcat, b, pa = params[3 * li: 3 * li + 3]
                h, sv = _fused_layer_fwd(h, wcat, b, pa if acts[li] else None, bias, mask, heads[li],
                                         channels[li], slope, save)
                chunk_saved.append(sv)
            if out is None:
                out = torch.empty(K, S, out_dim, dtype=h.dtype, device=x.device)
            out[k0:k1] = h[:, :S]
            if save:
                saved.append(chunk_saved)
        if out is None:
            out = x.new_empty(K, S, out_dim)
        ctx.meta, ctx.saved_chunks = meta, saved
        ctx.save_for_backward(x, block_ids, attn_bias, attn_mask, *params)
        return out

    @staticmethod
    @torch.amp.custom_bwd(device_type="cpu")
    def backward(ctx, gout):
        heads, channels, acts, slope, padded, chunk = ctx.meta
        x, block_ids, attn_bias, attn_mask, *params = ctx.saved_tensors
        L = len(heads)
        K, S, Fd = x.shape
        need_x = ctx.needs_input_grad[0]
        accs = [[None, None, None] for _ in range(L)]
        gx = torch.empty_like(x) if need_x else None
        step = max(1, chunk // padded)
        for ci, k0 in enumerate(range(0, K, step)):
            k1 = min(K, k0 + step)
            chunk_saved = ctx.saved_chunks[ci]
            g = gout[k0:k1]
            x0 = x[k0:k1]
            if padded != S:
                g = F.pad(g, (0, 0, 0, padded - S))
                x0 = F.pad(x0, (0, 0, 0, padded - S))
            # the inputs of layers 1.. are the previous layers' outputs: recompute them
            # from the saved pre-activations (cheap, in cache)
            ins = [x0]
            for li in range(L - 1):
                y = chunk_saved[li][3]
                pa = params[3 * li + 2]
                ins.append(torch.prelu(y, pa) if acts[li] else y)
            for li in reversed(range(L)):
                wcat, b, pa = params[3 * li: 3 * li + 3]
                g = _fused_layer_bwd(g, ins[li], wcat, pa if acts[li] else None, chunk_saved[li], heads[li],
                                     channels[li], slope, li > 0 or need_x, accs[li])
            if need_x:
                gx[k0:k1] = g[:, :S]
            ctx.saved_chunks[ci] = None
        grads = []
        for li in range(L):
            wcat, b, pa = params[3 * li: 3 * li + 3]
            gw, gb, gpa = accs[li]
            grads += [gw.to(wcat.dtype) if gw is not None else None, gb.to(b.dtype) if gb is not None else None,
                      gpa.reshape(pa.shape).to(pa.dtype) if (pa is not None and gpa is not None) else None]
        ctx.saved_chunks = None
        return (gx, None, None, None, None, *grads)


class GATEncoder(nn.Module):
    """Node encoder: (B, N, in_dim) float32 -> (B, N, heads*channels) node embeddings.

    ``edge_index`` is the one-hand graph (2, E) over ``num_nodes`` nodes; either left out
    comes from ``hand`` (default: the shipped hand): its 4-neighbour graph with self-loops
    and its taxel count. ``in_dim`` defaults to the width of the hand's canonical features."""

    def __init__(self, in_dim: Optional[int] = None, num_layers: int = 3, heads: int = 4, channels: int = 32,
                 edge_index: Optional[torch.Tensor] = None, num_nodes: Optional[int] = None,
                 backend: str = "dense", last_activation: bool = True, out_heads: Optional[int] = None,
                 out_channels: Optional[int] = None, hand: HandLike = None):
        super().__init__()
        if backend not in ("dense", "pyg"):
            raise ValueError(f"backend must be 'dense' or 'pyg', got {backend!r}")
        if num_layers < 1:
            raise ValueError("num_layers must be >= 1")
        if edge_index is None or num_nodes is None or in_dim is None:
            resolved = as_hand(hand)
            in_dim = canonical_width(resolved) if in_dim is None else in_dim
            edge_index = hand_edge_index(hand=resolved) if edge_index is None else edge_index
            num_nodes = int(resolved.num_taxels) if num_nodes is None else num_nodes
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
        # the dense path runs all layers in one fused autograd Function (exact; see
        # _FusedDenseGAT); False: layer by layer through GATLayer.forward_dense
        self.fused = True
        self.fused_chunk_rows = FUSED_CHUNK_ROWS
        self.set_graph(edge_index)

    def set_graph(self, edge_index: torch.Tensor) -> None:
        edge_index = torch.as_tensor(edge_index, dtype=torch.long)
        self.graph = BlockGraph(edge_index, self.num_nodes)
        dev = self.gat_layers[0].conv.lin.weight.device
        self.register_buffer("edge_index", edge_index.to(dev), persistent=False)
        self.register_buffer("attn_bias", self.graph.bias.to(dev), persistent=False)
        self.register_buffer("attn_has_in", self.graph.has_in.to(dev), persistent=False)
        self._batched_cache: dict = {}
        self._ids_cache: dict = {}

    def compile_dense(self, **kwargs) -> "GATEncoder":
        """Compile each layer's dense kernel with ``torch.compile`` (inductor fuses the
        elementwise work around the matmuls). Opt-in: the first call compiles (minutes on a
        small CPU); shapes are marked dynamic so the partial re-encoding does not recompile
        for every block count."""
        kwargs.setdefault("dynamic", True)
        self.fused = False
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
        # (an ONNX export records the layer-by-layer path: the tracer cannot see inside the fused
        # autograd.Function, and would store its output as a constant)
        if self.fused and not torch.onnx.is_in_onnx_export():
            key = (B, x.device)
            ids = self._ids_cache.get(key)
            if ids is None:
                ids = torch.arange(G, device=x.device).repeat(B)
                self._ids_cache = {key: ids}
            return self._run_fused(x.reshape(B * G, S, self.in_dim), ids).reshape(B, self.num_nodes, -1)
        h = self._pad(x.reshape(B, G, S, self.in_dim))
        has_in = None if self.graph.all_have_in else self.attn_has_in
        for layer in self.gat_layers:
            h = layer.forward_dense(h, self.attn_bias, has_in)
        return h[..., :S, :].reshape(B, self.num_nodes, -1)

    def _run_fused(self, xb: torch.Tensor, block_ids: torch.Tensor) -> torch.Tensor:
        params, heads, channels, acts = [], [], [], []
        slopes = {layer.negative_slope for layer in self.gat_layers}
        if len(slopes) != 1:  # pragma: no cover - every layer is built with the same slope
            raise ValueError("the fused path needs one LeakyReLU slope for all layers")
        for layer in self.gat_layers:
            params += list(_layer_params(layer))
            heads.append(layer.heads)
            channels.append(layer.channels)
            acts.append(layer.activation is not None)
        meta = (tuple(heads), tuple(channels), tuple(acts), slopes.pop(), self.graph.padded, self.fused_chunk_rows)
        mask = None if self.graph.all_have_in else self.attn_has_in.to(xb.dtype)
        return _FusedDenseGAT.apply(xb, block_ids, self.attn_bias, mask, meta, *params)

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
        if self.fused:
            return self._run_fused(xb, block_ids)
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
        self._ids_cache = {}
        return out
