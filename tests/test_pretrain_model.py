"""The pretraining model: masking statistics, the exact fast re-encoding, gradients, the
ablations, and the rotation augmentation."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import torch

import tacdex
from tacdex.pretrain.augment import euler_xyz_to_matrix, matrix_to_euler_xyz, random_rotations, rotate_features
from tacdex.pretrain.config import ModelConfig, ObjectiveConfig, PretrainConfig
from tacdex.pretrain.model import ForcePretrainer
from tacdex.pretrain.synthetic import grid_edge_index

torch.set_num_threads(1)  # the machine is shared: one thread avoids OpenMP oversubscription stalls
EI = torch.from_numpy(grid_edge_index())
SMALL = dict(channels=8)


def make(objective="lf+nf", backend="dense", **ocfg):
    return ForcePretrainer(ModelConfig(backend=backend, **SMALL), ObjectiveConfig(objective=objective, **ocfg), edge_index=EI)


def data(b=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, 120, 12, generator=g), torch.randn(b, 3, generator=g)


def assert_same_loss_and_gradients(a, b, x, nf, idx, grad_rtol):
    """Two pretrainers with equal weights give one loss and one gradient on one masked batch."""
    oa, ob = a(x, nf, mask_index=idx), b(x, nf, mask_index=idx)
    torch.testing.assert_close(oa.loss, ob.loss, atol=1e-5, rtol=1e-5)
    ga = torch.autograd.grad(oa.loss, list(a.parameters()))
    gb = torch.autograd.grad(ob.loss, list(b.parameters()))
    for u, v in zip(ga, gb):
        torch.testing.assert_close(u, v, atol=1e-5, rtol=grad_rtol)


def test_mask_count_uniqueness_and_uniformity():
    m = make(mask_rate=0.01)
    counts = torch.zeros(64 * 120)
    g = torch.Generator().manual_seed(0)
    for _ in range(400):
        idx = m.sample_mask(64, generator=g)
        assert idx.numel() == int(0.01 * 64 * 120) == 76
        assert idx.unique().numel() == idx.numel()
        counts[idx] += 1
    # each of the 7680 node slots is hit ~ 400 * 76 / 7680 = 3.96 times; binomial spread
    per_taxel = counts.view(64, 120).sum(0)  # expected 253 per taxel, sd ~ 16
    assert abs(float(per_taxel.sum()) - 400 * 76) < 1e-3
    assert float(per_taxel.std()) < 30 and float(per_taxel.min()) > 180


def test_mask_sets_only_force_columns_to_minus_one():
    m = make()
    x, _ = data()
    idx = m.sample_mask(32, generator=torch.Generator().manual_seed(1))
    xm = m.apply_mask(x, idx).view(-1, 12)
    flat = x.view(-1, 12)
    assert torch.all(xm[idx, 9:] == -1.0)
    assert torch.equal(xm[idx, :9], flat[idx, :9])
    keep = torch.ones(flat.shape[0], dtype=torch.bool)
    keep[idx] = False
    assert torch.equal(xm[keep], flat[keep])


@pytest.mark.parametrize("ocfg", [{}, {"mask_rate": 0.2}])
def test_fast_reencode_equals_full_reencode(ocfg):
    torch.manual_seed(0)
    m = make(**ocfg)
    x, nf = data()
    idx = m.sample_mask(32, generator=torch.Generator().manual_seed(2))
    outs = []
    for fast in (True, False):
        o = m(x, nf, mask_index=idx, fast=fast, generator=torch.Generator().manual_seed(5))
        outs.append((o, torch.autograd.grad(o.loss, list(m.parameters()))))
    (a, ga), (b, gb) = outs
    torch.testing.assert_close(a.lf_pred, b.lf_pred, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(a.nf_pred, b.nf_pred, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a.loss, b.loss, atol=1e-6, rtol=1e-6)
    for u, v in zip(ga, gb):
        torch.testing.assert_close(u, v, atol=1e-6, rtol=1e-4)


def test_dense_and_pyg_pretrainers_agree():
    torch.manual_seed(0)
    a = make()
    b = make(backend="pyg")
    b.load_state_dict(a.state_dict())
    x, nf = data()
    idx = a.sample_mask(32, generator=torch.Generator().manual_seed(3))
    assert_same_loss_and_gradients(a, b, x, nf, idx, grad_rtol=1e-3)


@pytest.mark.parametrize("objective", ["lf+nf", "lf", "nf"])
def test_gradients_reach_every_parameter_and_ablations(objective):
    m = make(objective)
    names = {n.split(".")[0] for n, _ in m.named_parameters()}
    assert ("nf_head" in names) == (objective != "lf")
    assert ("decoder" in names) == (objective != "nf")
    x, nf = data()
    o = m(x, nf)
    assert (o.lf_loss is None) == (objective == "nf") and (o.nf_loss is None) == (objective == "lf")
    if objective == "lf+nf":
        torch.testing.assert_close(o.loss, o.lf_loss + o.nf_loss)
    o.loss.backward()
    for n, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, n


def test_loss_weights():
    m = ForcePretrainer(ModelConfig(**SMALL), ObjectiveConfig(lf_weight=0.3, nf_weight=2.0), edge_index=EI)
    x, nf = data()
    o = m(x, nf)
    torch.testing.assert_close(o.loss, 0.3 * o.lf_loss + 2.0 * o.nf_loss)


def test_config_overrides_and_validation(tmp_path):
    cfg = PretrainConfig().override(["optim.lr=3e-4", "objective.objective=lf", "augment.rotation=false"])
    assert cfg.optim.lr == 3e-4 and cfg.objective.objective == "lf" and cfg.augment.rotation is False
    cfg.save(tmp_path / "c.json")
    assert PretrainConfig.load(tmp_path / "c.json") == cfg
    with pytest.raises(ValueError, match="unknown config key 'optim.lrr'; valid keys in optim: optim.lr, "):
        PretrainConfig().override(["optim.lrr=1"])
    with pytest.raises(ValueError, match="objective.objective"):
        PretrainConfig().override(["objective.objective=both"])
    d = PretrainConfig()
    assert (d.objective.mask_rate, d.objective.mask_value, d.optim.lr, d.optim.batch_size) == (0.01, -1.0, 1e-3, 512)


def test_retired_options_in_a_saved_config(tmp_path):
    # a config.json (or a checkpoint's config) of an earlier version holds the four options no
    # run used: at their defaults they are dropped, set otherwise the load is refused in one line
    from tacdex.config_overrides import RetiredOptionError

    old = PretrainConfig().to_dict()
    old["objective"].update(mask_mode="value", remask=False, replace_rate=0.0)
    old["augment"]["rotation_dist"] = "euler"
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert PretrainConfig.load(tmp_path / "old.json") == PretrainConfig()
    for section, name, value in [("objective", "mask_mode", "token"), ("objective", "remask", True),
                                 ("objective", "replace_rate", 0.2), ("augment", "rotation_dist", "haar")]:
        bad = json.loads(json.dumps(old))
        bad[section][name] = value
        message = (rf"^{section}\.{name}={re.escape(repr(value))}: this option was retired in session 20 "
                   r"\(see results/sort-pretrain/README.md\); a config may hold it only at its default, ")
        with pytest.raises(RetiredOptionError, match=message):
            PretrainConfig.from_dict(bad)
        with pytest.raises(RetiredOptionError, match=message):
            PretrainConfig().override([f"{section}.{name}={value}"])


# ----------------------------------------------------------------------------- rotation

def test_euler_round_trip_and_rotation_properties():
    g = torch.Generator().manual_seed(0)
    e = (torch.rand(500, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([2 * math.pi, 0.98 * math.pi, 2 * math.pi], dtype=torch.float64)
    r = euler_xyz_to_matrix(e)
    torch.testing.assert_close(matrix_to_euler_xyz(r), e)
    rot = random_rotations(100, generator=g)
    torch.testing.assert_close(rot @ rot.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(100, 3, 3))
    torch.testing.assert_close(torch.linalg.det(rot), torch.ones(100, dtype=torch.float64))


def test_rotation_on_golden_features(reference_dir):
    gold = np.load(reference_dir / "golden_leap_paxini.npz")
    f = torch.from_numpy(gold["feature12"])
    pose = torch.from_numpy(gold["sensor_pose"]).repeat_interleave(15, dim=1)  # (N,120,4,4)
    # our Euler convention reproduces the golden sensor orientations
    torch.testing.assert_close(euler_xyz_to_matrix(f[..., 3:6] * math.pi), pose[..., :3, :3], atol=1e-12, rtol=0)
    rot = random_rotations(f.shape[0], generator=torch.Generator().manual_seed(1))
    nf = torch.from_numpy(gold["net_force"])
    f2, nf2 = rotate_features(f, rot, nf)
    torch.testing.assert_close(f2[..., 0:3], torch.einsum("bij,bnj->bni", rot, pose[..., :3, 3]))
    torch.testing.assert_close(euler_xyz_to_matrix(f2[..., 3:6] * math.pi), rot[:, None] @ pose[..., :3, :3])
    assert torch.equal(f2[..., 6:], f[..., 6:])  # canonical taxels and local forces unchanged
    torch.testing.assert_close(nf2, torch.einsum("bij,bj->bi", rot, nf))


def test_rotation_matches_featurize_base_rotation():
    hand = tacdex.load_hand()
    from tacdex.pretrain.synthetic import synthetic_episodes
    ep = synthetic_episodes(1, 50, seed=3, hand=hand)[0]
    rot = random_rotations(50, generator=torch.Generator().manual_seed(2))
    plain = hand.featurize(ep["joints"], ep["raw_force"])
    turned = hand.featurize(ep["joints"], ep["raw_force"], base_rotation=rot.numpy())
    for key, taxel_pos in (("canonical", False), ("raw9", False)):
        x2, nf2 = rotate_features(torch.from_numpy(plain[key]).double(), rot, torch.from_numpy(plain["net_force"]).double())
        ref = torch.from_numpy(turned[key]).double()
        # Euler angles are unique away from gimbal lock; compare rotation matrices
        torch.testing.assert_close(x2[..., :3], ref[..., :3], atol=2e-6, rtol=0)
        torch.testing.assert_close(euler_xyz_to_matrix(x2[..., 3:6] * math.pi), euler_xyz_to_matrix(ref[..., 3:6] * math.pi), atol=2e-5, rtol=0)
        torch.testing.assert_close(x2[..., 6:], ref[..., 6:], atol=1e-6, rtol=0)
        torch.testing.assert_close(nf2, torch.from_numpy(turned["net_force"]).double(), atol=1e-4, rtol=1e-5)


@pytest.mark.slow
def test_compiled_dense_kernels_match_eager():
    """model.compile=true (torch.compile'd GAT kernels, dynamic shapes): same losses and
    gradients as eager, over masks with different numbers of re-encoded blocks."""
    torch.manual_seed(0)
    eager = ForcePretrainer(ModelConfig(**SMALL), ObjectiveConfig(), edge_index=EI)
    torch.manual_seed(0)
    comp = ForcePretrainer(ModelConfig(compile=True, **SMALL), ObjectiveConfig(), edge_index=EI)
    x, nf = data(16)
    for seed in range(3):
        idx = eager.sample_mask(16, generator=torch.Generator().manual_seed(seed))
        assert_same_loss_and_gradients(eager, comp, x, nf, idx, grad_rtol=1e-4)
