"""The GAT encoder: the dense fast path equals PyG's GATConv path, gradients, the
official checkpoint golden and the official layout round trip."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import tacdex
from tacdex.models import GATEncoder, load_official_encoder, ours_to_official, save_official
from tacdex.models.gat import BlockGraph, batch_edge_index
from tacdex.pretrain.synthetic import grid_edge_index

from conftest import require_reference

torch.set_num_threads(1)  # the machine is shared: one thread avoids OpenMP oversubscription stalls


@pytest.fixture
def ref():
    require_reference("official_encoder_golden.npz")
    return require_reference("3dtacdex_encoder.pt").parent


def test_block_graph_finds_sensor_blocks():
    g = BlockGraph(torch.from_numpy(grid_edge_index()), 120)
    assert (g.groups, g.block) == (8, 15)
    assert g.all_have_in
    # one edge across sensors forces a single block
    ei = torch.cat([torch.from_numpy(grid_edge_index()), torch.tensor([[3], [100]])], 1)
    g2 = BlockGraph(ei, 120)
    assert (g2.groups, g2.block) == (1, 120)


@pytest.mark.parametrize("graph", ["grid", "odd"])
def test_dense_equals_pyg_forward_and_grad(graph):
    torch.manual_seed(0)
    ei = torch.from_numpy(grid_edge_index())
    if graph == "odd":
        # duplicate edges, a cross-sensor edge, and a node (7) with no incoming edge at all
        keep = ei[1] != 7
        ei = torch.cat([ei[:, keep], torch.tensor([[1, 1, 20], [2, 2, 100]])], 1)
    enc = GATEncoder(in_dim=12, edge_index=ei)
    x = torch.randn(5, 120, 12)
    y_dense = enc(x, backend="dense")
    y_pyg = enc(x, backend="pyg")
    assert y_dense.shape == (5, 120, 128)
    torch.testing.assert_close(y_dense, y_pyg, atol=2e-5, rtol=1e-4)
    w = torch.randn_like(y_dense)
    g_dense = torch.autograd.grad((y_dense * w).sum(), list(enc.parameters()))
    g_pyg = torch.autograd.grad((y_pyg * w).sum(), list(enc.parameters()))
    for a, b in zip(g_dense, g_pyg):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-3)


def test_general_pyg_batch_path_matches():
    from torch_geometric.data import Batch, Data
    torch.manual_seed(1)
    ei = torch.from_numpy(grid_edge_index())
    enc = GATEncoder(in_dim=9, edge_index=ei)
    x = torch.randn(3, 120, 9)
    batch = Batch.from_data_list([Data(x=x[i], edge_index=ei) for i in range(3)])
    y = enc.forward_graph(batch.x, batch.edge_index).view(3, 120, -1)
    torch.testing.assert_close(y, enc(x), atol=2e-5, rtol=1e-4)
    assert torch.equal(batch.edge_index, batch_edge_index(ei, 3, 120))


def test_gradients_reach_every_parameter():
    enc = GATEncoder(in_dim=12, edge_index=torch.from_numpy(grid_edge_index()))
    enc(torch.randn(2, 120, 12)).square().sum().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_bad_input_shape_names_the_fix():
    enc = GATEncoder(in_dim=12, edge_index=torch.from_numpy(grid_edge_index()))
    with pytest.raises(ValueError, match=r"\(B, 120, 12\)"):
        enc(torch.randn(2, 119, 12))


@pytest.mark.parametrize("backend", ["dense", "pyg"])
def test_official_checkpoint_golden(backend, ref):
    g = np.load(ref / "official_encoder_golden.npz")
    enc = load_official_encoder(ref / "3dtacdex_encoder.pt", edge_index=torch.from_numpy(g["edge_index_frame0"]),
                                backend=backend)
    with torch.no_grad():
        out = enc(torch.from_numpy(g["feature12"]))
    assert out.shape == (8, 120, 128) and out.dtype == torch.float32
    assert np.abs(out.numpy() - g["embedding"]).max() < 1e-5


def test_official_checkpoint_with_the_hands_own_graph(ref):
    hand = tacdex.load_hand()
    g = np.load(ref / "official_encoder_golden.npz")
    ours = {tuple(e) for e in np.asarray(hand.edge_index(kind="four", self_loops=True)).T.tolist()}
    theirs = {tuple(e) for e in g["edge_index_frame0"].T.tolist()}
    assert ours == theirs
    enc = load_official_encoder(ref / "3dtacdex_encoder.pt")  # graph from tacdex_core
    with torch.no_grad():
        out = enc(torch.from_numpy(g["feature12"]))
    assert np.abs(out.numpy() - g["embedding"]).max() < 1e-5


def test_official_layout_round_trip(tmp_path, ref):
    official = torch.load(ref / "3dtacdex_encoder.pt", map_location="cpu", weights_only=True)
    g = np.load(ref / "official_encoder_golden.npz")
    ei = torch.from_numpy(g["edge_index_frame0"])
    enc = load_official_encoder(ref / "3dtacdex_encoder.pt", edge_index=ei)
    sd = ours_to_official(enc)
    assert set(sd) == set(official)
    for k in official:
        assert sd[k].shape == official[k].shape, k
        if k != "activation.weight":
            assert torch.equal(sd[k], official[k]), k
    save_official(enc, tmp_path / "enc.pt")
    again = load_official_encoder(tmp_path / "enc.pt", edge_index=ei)
    x = torch.from_numpy(g["feature12"])
    with torch.no_grad():
        assert torch.equal(again(x), enc(x))


def test_our_encoder_saves_in_official_layout(tmp_path):
    ei = torch.from_numpy(grid_edge_index())
    enc = GATEncoder(in_dim=12, edge_index=ei)
    save_official(enc, tmp_path / "e.pt")
    sd = torch.load(tmp_path / "e.pt", weights_only=True)
    assert torch.equal(sd["gat_layers.1.lin_src.weight"], sd["gat_layers.1.lin_dst.weight"])
    assert sd["gat_layers.0.lin_src.weight"].shape == (128, 12) and sd["gat_layers.2.att_dst"].shape == (1, 4, 32)
    back = load_official_encoder(tmp_path / "e.pt", edge_index=ei)
    x = torch.randn(2, 120, 12)
    with torch.no_grad():
        assert torch.equal(back(x), enc(x))


@pytest.mark.parametrize("graph", ["grid", "odd"])
def test_fused_dense_equals_layer_by_layer(graph):
    """The fused dense Function (all layers, chunked, hand-written backward) computes the
    same outputs and gradients as GATLayer.forward_dense layer by layer, in float64 so the
    comparison is exact up to rounding; chunks smaller than the batch and a ragged last
    chunk; forward_blocks too."""
    torch.manual_seed(0)
    ei = torch.from_numpy(grid_edge_index())
    if graph == "odd":
        keep = ei[1] != 7
        ei = torch.cat([ei[:, keep], torch.tensor([[1, 1, 20], [2, 2, 100]])], 1)
    enc = GATEncoder(in_dim=12, edge_index=ei).double()
    enc.fused_chunk_rows = 3 * enc.graph.padded
    x = torch.randn(7, 120, 12, dtype=torch.float64, requires_grad=True)
    G, S = enc.graph.groups, enc.graph.block
    ids = torch.tensor([0, G - 1, G // 2, 0])
    xb = torch.randn(4, S, 12, dtype=torch.float64, requires_grad=True)
    res = {}
    for fused in (True, False):
        enc.fused = fused
        y, yb = enc(x), enc.forward_blocks(xb, ids)
        torch.manual_seed(1)
        loss = (y * torch.randn_like(y)).sum() + (yb * torch.randn_like(yb)).sum()
        res[fused] = (y, yb, torch.autograd.grad(loss, [x, xb, *enc.parameters()]))
    for a, b in zip(res[True][:2], res[False][:2]):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=1e-10)
    for a, b in zip(res[True][2], res[False][2]):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=1e-10)


def test_fused_dense_float32_and_bf16_autocast():
    torch.manual_seed(0)
    enc = GATEncoder(in_dim=12, edge_index=torch.from_numpy(grid_edge_index()))
    x = torch.randn(9, 120, 12)
    outs = {}
    for fused in (True, False):
        enc.fused = fused
        y = enc(x)
        g = torch.autograd.grad(y.square().mean(), list(enc.parameters()))
        outs[fused] = (y, g)
    torch.testing.assert_close(outs[True][0], outs[False][0], atol=1e-5, rtol=1e-5)
    for a, b in zip(outs[True][1], outs[False][1]):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    enc.fused = True
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = enc(x)
        loss = y.float().square().mean()
    loss.backward()
    assert torch.isfinite(y.float()).all()
    for p in enc.parameters():
        assert p.grad is not None and p.grad.dtype == torch.float32 and torch.isfinite(p.grad).all()
    # the fused GAT runs in float32 under autocast (bf16 goes to the GEMM-heavy heads)
    assert y.dtype == torch.float32
    torch.testing.assert_close(y, outs[False][0], atol=1e-5, rtol=1e-5)
