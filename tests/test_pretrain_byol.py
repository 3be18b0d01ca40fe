"""BYOL pretraining of the T-DEX tactile-image encoder: augmentations, the EMA target,
a short run whose checkpoint initialises build_tactile_encoder("tdex")."""
from __future__ import annotations

import pytest
import torch

from tacdex.pretrain.byol import BYOL, BYOLConfig, gaussian_blur3, pretrain_byol, random_resized_crop

torch.set_num_threads(1)


def test_crop_and_blur_identity_when_not_applied_and_change_when_applied():
    x = torch.rand(6, 3, 12, 12)
    torch.testing.assert_close(random_resized_crop(x, p=0.0), x, atol=1e-6, rtol=0)
    torch.testing.assert_close(gaussian_blur3(x, p=0.0), x)
    g = torch.Generator().manual_seed(0)
    c = random_resized_crop(x, p=1.0, scale=(0.5, 0.6), generator=g)
    assert c.shape == x.shape and not torch.allclose(c, x)
    b = gaussian_blur3(x, p=1.0, generator=g)
    assert b.shape == x.shape and b.std() < x.std()  # blurring smooths
    const = torch.ones(2, 3, 12, 12)
    torch.testing.assert_close(gaussian_blur3(const, p=1.0), const)  # kernels sum to one


def test_byol_loss_and_ema_target():
    from tacdex.models import TDexEncoder
    cfg = BYOLConfig(proj_hidden=32, proj_dim=16, tau=0.5)
    m = BYOL(TDexEncoder(channels=(8, 16), out_dim=16), cfg)
    loss = m.loss(torch.rand(8, 3, 12, 12), torch.Generator().manual_seed(0))
    assert 0 <= float(loss.detach()) <= 8
    loss.backward()
    assert all(p.grad is None for p in m.target.parameters())
    assert m.online.fc.weight.grad is not None and m.predictor[0].weight.grad is not None
    t0 = m.target["enc"].fc.weight.clone()
    with torch.no_grad():
        m.online.fc.weight.add_(1.0)
    m.update_target()
    torch.testing.assert_close(m.target["enc"].fc.weight, 0.5 * t0 + 0.5 * m.online.fc.weight)


def test_short_byol_run_initialises_the_tdex_encoder(tmp_path):
    import tacdex

    hand = tacdex.load_hand()
    from tacdex.models import build_tactile_encoder
    from tacdex.pretrain.data import build_cache
    from tacdex.pretrain.synthetic import synthetic_episodes
    cache = build_cache(synthetic_episodes(4, 60, seed=0, hand=hand), tmp_path / "c", hand=hand, progress=False)
    cfg = BYOLConfig(steps=6, batch_size=32, eval_every=3, log_every=2, proj_hidden=64, proj_dim=32, progress=False,
                     val_fraction=0.25)
    m = pretrain_byol(cfg, cache, tmp_path / "out", hand)
    assert m["step"] == 6 and m["best"] is not None
    for f in ("best.pt", "last.pt", "metrics.json", "loss_curve.png", "config.json"):
        assert (tmp_path / "out" / f).exists(), f
    enc = build_tactile_encoder("tdex", pretrained=str(tmp_path / "out" / "best.pt"))
    ck = torch.load(tmp_path / "out" / "best.pt", weights_only=True)
    assert torch.equal(enc.fc.weight, ck["encoder"]["fc.weight"])
    # the encoder directory (safetensors + config.json) holds the same weights
    assert torch.equal(build_tactile_encoder("tdex", pretrained=str(tmp_path / "out" / "encoder")).fc.weight, enc.fc.weight)
    img = torch.from_numpy(hand.tactile_image(cache.array("raw_force")[:3].astype("float64")))
    assert enc({"tactile_image": img}).shape == (3, 128)
    # resume: already at the last step, nothing more to do
    assert pretrain_byol(cfg, cache, tmp_path / "out", hand)["step"] == 6
