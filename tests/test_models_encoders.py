"""The one tactile-encoder interface: build_tactile_encoder for every name, shapes,
input keys, gradients, load_pretrained (the one-frame inference time is measured by benches/pretrain.py, not asserted here)."""
from __future__ import annotations


import pytest
import torch

from tacdex.models import ENCODER_NAMES, build_tactile_encoder, load_pretrained, save_official
from tacdex.pretrain.synthetic import grid_edge_index

torch.set_num_threads(1)  # the machine is shared: one thread avoids OpenMP oversubscription stalls
EI = torch.from_numpy(grid_edge_index())


def fake_tac(b: int = 4) -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "canonical": torch.randn(b, 120, 12, generator=g),
        "raw9": torch.randn(b, 120, 9, generator=g),
        "taxel_xyz": torch.randn(b, 120, 3, generator=g) * 0.05,
        "flat_force": torch.randn(b, 360, generator=g),
        "tactile_image": torch.randn(b, 3, 12, 20, generator=g),
        "net_force": torch.randn(b, 3, generator=g),
    }


def build(name, **kw):
    if name in ("ours", "gnn", "no_cr"):
        kw.setdefault("edge_index", EI)
    return build_tactile_encoder(name, **kw)


@pytest.mark.parametrize("name,out_dim,keys", [
    ("ours", 512, ("canonical",)), ("gnn", 512, ("raw9",)), ("no_cr", 512, ("canonical", "taxel_xyz")),
    ("hato", 64, ("flat_force",)), ("tdex", 128, ("tactile_image",)), ("moments", 512, ("canonical", "taxel_xyz")),
])
def test_shapes_keys_and_gradients(name, out_dim, keys):
    enc = build(name)
    assert enc.out_dim == out_dim and tuple(enc.input_keys) == keys
    tac = fake_tac()
    y = enc(tac)
    assert y.shape == (4, out_dim) and y.dtype == torch.float32 and torch.isfinite(y).all()
    y.square().mean().backward()
    for pname, p in enc.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"{name}: no gradient for {pname}"
    with pytest.raises(KeyError, match=keys[-1]):
        enc({k: v for k, v in tac.items() if k != keys[-1]})


def test_names_are_exactly_the_contract():
    assert set(ENCODER_NAMES) == {"ours", "gnn", "hato", "tdex", "no_cr", "moments"}
    with pytest.raises(ValueError, match="choose from"):
        build_tactile_encoder("resnet")


def test_gat_node_embeddings_and_no_cr_uses_raw_positions():
    tac = fake_tac(2)
    ours, no_cr = build("ours"), build("no_cr")
    no_cr.load_state_dict(ours.state_dict())
    assert ours.node_embeddings(tac).shape == (2, 120, 128)
    # same weights: identical when the raw positions equal the canonical columns, different otherwise
    same = dict(tac, taxel_xyz=tac["canonical"][..., 6:9].clone())
    torch.testing.assert_close(ours(same), no_cr(same))
    assert not torch.allclose(ours(tac), no_cr(tac))


@pytest.mark.parametrize("readout, pool, other", [("sensor_mean", "mean", "amax"), ("sensor_max", "amax", "mean")])
def test_pad_readouts_pool_each_pads_node_embeddings(readout, pool, other):
    import tacdex
    hand = tacdex.load_hand()
    enc = build("ours", readout=readout, proj_dim=32)
    tac = fake_tac(2)
    nodes = enc.node_embeddings(tac)
    pads = torch.stack([getattr(nodes[:, s:s + n], pool)(1) for s, n in hand.sensor_taxels], dim=1)
    torch.testing.assert_close(enc(tac), enc.proj(pads.flatten(1)))
    assert enc.proj.in_features == len(hand.sensor_taxels) * enc.node_dim
    assert not torch.allclose(pads, torch.stack([getattr(nodes[:, s:s + n], other)(1) for s, n in hand.sensor_taxels], dim=1))
    # the frozen-feature split (what training caches) gives the same output
    torch.testing.assert_close(enc.head(enc.frozen_features(tac)), enc(tac))
    with pytest.raises(ValueError, match="readout"):
        build("ours", readout="max")


def test_hato_normalizer():
    enc = build("hato")
    tac = fake_tac()
    mean, std = tac["flat_force"].mean(0), tac["flat_force"].std(0)
    ref = enc.mlp((tac["flat_force"] - mean) / std)
    enc.set_normalizer(mean, std)
    torch.testing.assert_close(enc(tac), ref)


def test_load_pretrained_from_official_layout_and_feature_check(tmp_path):
    src = build("ours")
    save_official(src.gat, tmp_path / "official.pt")
    dst = build("ours")
    load_pretrained(dst, tmp_path / "official.pt")
    tac = fake_tac(2)
    torch.testing.assert_close(dst.node_embeddings(tac), src.node_embeddings(tac))
    torch.save({"encoder": src.gat.state_dict(), "feature": "canonical"}, tmp_path / "ckpt.pt")
    dst2 = build_tactile_encoder("ours", edge_index=EI, pretrained=str(tmp_path / "ckpt.pt"))
    torch.testing.assert_close(dst2.node_embeddings(tac), src.node_embeddings(tac))
    with pytest.raises(ValueError, match="pretrained on 'canonical'"):
        load_pretrained(build("gnn"), tmp_path / "ckpt.pt")
    with pytest.raises(ValueError, match="does not fit"):
        torch.save({"encoder": build("gnn").gat.state_dict()}, tmp_path / "gnn.pt")
        load_pretrained(build("ours"), tmp_path / "gnn.pt")


def test_contact_moments_read_a_pads_shape_apart_from_how_hard_it_is_pressed():
    """A line of pressure along x and one along z on the same pad: their second moments tell
    them apart, the centre is where the pressure is, and pressing twice as hard changes only the
    log total."""
    from tacdex.models.encoders import MOMENT_FEATURES, contact_moments

    xs = torch.tensor([-1.0, 0.0, 1.0])
    grid = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(9, 2)  # (x, z) on a 3x3 pad
    xyz = torch.stack([grid[:, 0], torch.zeros(9), grid[:, 1]], -1).unsqueeze(0)  # (1, 9, 3)
    along_x = (grid[:, 1] == 0).float().unsqueeze(0)  # the middle row
    along_z = (grid[:, 0] == 1).float().unsqueeze(0)  # the right column
    size = torch.ones(1)
    mx, mz = contact_moments(along_x, xyz, [(0, 9)], size)[0], contact_moments(along_z, xyz, [(0, 9)], size)[0]
    assert mx.shape == (MOMENT_FEATURES,)
    # layout: centre (x, y, z), upper triangle (xx, xy, xz, yy, yz, zz), log total
    xx, zz = 3, 8
    assert mx[xx] > 0.5 and mx[zz] < 1e-6 and mz[zz] > 0.5 and mz[xx] < 1e-6
    torch.testing.assert_close(mz[:3], torch.tensor([1.0, 0.0, 0.0]), atol=1e-5, rtol=0)
    hard = contact_moments(2 * along_x, xyz, [(0, 9)], size)[0]
    torch.testing.assert_close(hard[:-1], mx[:-1], atol=1e-5, rtol=0)
    assert hard[-1] > mx[-1] + 0.6


def test_the_contact_moments_readout_reads_positions_and_splits_like_the_others():
    import tacdex
    hand = tacdex.load_hand()
    enc = build("ours", readout="contact_moments", proj_dim=32)
    assert enc.input_keys == ("canonical", "taxel_xyz")
    tac = fake_tac(2)
    assert enc.frozen_features(tac).shape == (2, enc.frozen_dim)
    torch.testing.assert_close(enc.head(enc.frozen_features(tac)), enc(tac))
    # the moments move with the taxel positions, the embeddings do not
    moved = dict(tac, taxel_xyz=tac["taxel_xyz"] * torch.linspace(0.5, 1.5, 120).view(1, 120, 1))
    assert not torch.allclose(enc(moved), enc(tac))
    with pytest.raises(KeyError, match="taxel_xyz"):
        enc({k: v for k, v in tac.items() if k != "taxel_xyz"})
    assert enc.proj.in_features == len(hand.sensor_taxels) * (enc.node_dim + 10)
