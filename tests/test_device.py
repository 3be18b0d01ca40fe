"""The training loops and the policy on a device named as a parameter (issue 16's GPU path).

Every test here runs once per device torch sees: the CPU everywhere, and "cuda" where a GPU
is present, so that the same assertions check the CUDA code paths (placement, pinned host
copies, the autocast device, checkpoints that load on a CPU) on a GPU machine. On a CPU-only
machine the CUDA cases are not collected; what can be checked there is that the loops honour
an explicit device, that their results do not depend on how the device was named, that a run
moves between devices on resume, and that a device that is not there is a one-line error."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import tacdex
from tacdex.errors import InputError
from tacdex.runtime import resolve_device, to_device

torch.set_num_threads(1)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
HAND = tacdex.load_hand()


# -- naming a device -----------------------------------------------------------------------------
def test_resolve_device_names_and_errors():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    assert resolve_device("auto") == (torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu"))
    for bad in ("gpu", "cuda:x", "cuda:", ""):
        with pytest.raises(InputError, match="use 'auto', 'cpu', 'cuda' or 'cuda:N'"):
            resolve_device(bad)
    if torch.cuda.is_available():
        assert resolve_device("cuda", local_rank=0) == torch.device("cuda", 0)
        with pytest.raises(InputError, match="CUDA device 99 asked for"):
            resolve_device("cuda:99")
    else:
        for name in ("cuda", "cuda:0"):
            with pytest.raises(InputError, match="torch sees no CUDA device"):
                resolve_device(name)


@pytest.mark.parametrize("device", DEVICES)
def test_to_device_places_and_keeps_values(device):
    dev = resolve_device(device)
    t = torch.arange(6.0).reshape(2, 3)
    out = to_device(t, dev)
    assert out.device.type == dev.type
    assert torch.equal(out.cpu(), t)


# -- force pretraining -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def play(tmp_path_factory):
    from tacdex.pretrain.data import build_cache
    from tacdex.pretrain.synthetic import synthetic_episodes

    d = tmp_path_factory.mktemp("play")
    return build_cache(synthetic_episodes(6, 60, seed=5, hand=HAND), d / "cache", hand=HAND, progress=False)


def _pretrain_cfg(device: str, steps: int = 4):
    from tacdex.pretrain.config import PretrainConfig

    cfg = PretrainConfig()
    cfg.model.channels = 8
    cfg.optim.batch_size = 32
    cfg.optim.steps = steps
    cfg.run.eval_every = cfg.run.save_every = 2
    cfg.run.log_every = 1
    cfg.run.progress = False
    cfg.run.device = device
    cfg.data.val_fraction = 0.25
    return cfg


@pytest.mark.parametrize("device", DEVICES)
def test_pretraining_runs_on_the_device_and_matches_the_cpu(play, tmp_path, device):
    from tacdex.models import build_tactile_encoder
    from tacdex.pretrain.train import pretrain

    m = pretrain(_pretrain_cfg(device), play, tmp_path / "dev")
    assert m["device"] == str(resolve_device(device))
    ref = pretrain(_pretrain_cfg("cpu"), play, tmp_path / "cpu")
    assert ref["device"] == "cpu"
    # the same draws (masks and rotations come from the CPU generator) and the same losses
    dev_loss = [r["loss"] for r in m["history"]["train"]]
    cpu_loss = [r["loss"] for r in ref["history"]["train"]]
    np.testing.assert_allclose(dev_loss, cpu_loss, rtol=1e-3)
    # the checkpoint opens on a CPU-only machine, and the policy's encoder loads it
    ck = torch.load(tmp_path / "dev" / "best.pt", map_location="cpu", weights_only=True)
    assert all(t.device.type == "cpu" for t in ck["encoder"].values())
    for pretrained in ("best.pt", "encoder"):
        enc = build_tactile_encoder("ours", pretrained=str(tmp_path / "dev" / pretrained), channels=8)
        assert all(p.device.type == "cpu" for p in enc.parameters())


@pytest.mark.parametrize("device", DEVICES)
def test_pretraining_resumes_on_another_device(play, tmp_path, device):
    """run.device says where a run executes, not what it computes: a run started on one
    device continues on another, with the optimizer state moved along."""
    from tacdex.pretrain.train import pretrain

    pretrain(_pretrain_cfg(device, steps=4), play, tmp_path / "run", max_steps=2)
    m = pretrain(_pretrain_cfg("cpu", steps=4), play, tmp_path / "run")
    assert m["step"] == 4 and m["device"] == "cpu"
    straight = pretrain(_pretrain_cfg("cpu", steps=4), play, tmp_path / "straight")
    np.testing.assert_allclose([r["loss"] for r in m["history"]["train"]],
                               [r["loss"] for r in straight["history"]["train"]], rtol=1e-3)


@pytest.mark.parametrize("device", DEVICES)
def test_byol_runs_on_the_device(play, tmp_path, device):
    from tacdex.pretrain.byol import BYOLConfig, pretrain_byol

    cfg = BYOLConfig(steps=3, batch_size=16, eval_every=3, log_every=1, proj_hidden=32, proj_dim=16, progress=False,
                     val_fraction=0.25, device=device)
    m = pretrain_byol(cfg, play, tmp_path / "byol", HAND)
    assert m["step"] == 3 and np.isfinite(m["best"]["val_byol_loss"])
    ck = torch.load(tmp_path / "byol" / "best.pt", map_location="cpu", weights_only=True)
    assert all(t.device.type == "cpu" for t in ck["encoder"].values())


def test_pretrain_cli_names_a_missing_device(capsys, tmp_path):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present: nothing is missing")
    from tacdex.cli import main

    capsys.readouterr()
    assert main(["pretrain", "--synthetic", "1", "--synthetic-frames", "20", "--steps", "1", "--device", "cuda",
                 "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tacdex: error: device 'cuda'") and "no CUDA device" in err and "\n" not in err, err


# -- policy training and acting ---------------------------------------------------------------------
TINY = ["train.threads=1", "train.batch_size=8", "train.lr_warmup_steps=2", "train.log_every=1",
        "vision.image_size=(32,32)", "vision.crop_size=(28,28)", "vision.widths=(8,16)", "vision.feature_dim=16",
        "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4",
        "train.num_steps=3", "train.checkpoint_every=3"]


@pytest.fixture(scope="module")
def tiny_buffer():
    from tacdex.data.synthetic import synthetic_buffer

    return synthetic_buffer(2, 12, image_size=(32, 32), seed=3)


@pytest.mark.parametrize("method", ["dp", "ours"])
@pytest.mark.parametrize("device", DEVICES)
def test_policy_trains_and_acts_on_the_device(tmp_path, tiny_buffer, device, method):
    from tacdex.policy import Policy, method_config, train

    extra = ["tactile.require_pretrained=false", "tactile.net_force_frames=2"] if method == "ours" else []
    r = train(method_config(method, TINY + extra + [f"train.device={device}"]), tiny_buffer, tmp_path / "dev", progress=False)
    ref = train(method_config(method, TINY + extra + ["train.device=cpu"]), tiny_buffer, tmp_path / "cpu", progress=False)
    np.testing.assert_allclose([l for _, l in r["history"]], [l for _, l in ref["history"]], rtol=1e-3)
    assert json.loads((tmp_path / "dev" / "config.json").read_text())["train"]["device"] == device

    ep = tiny_buffer.get_episode(0)
    obs = {k: ep[k][0] for k in ("image", "joints", "raw_force", "arm_pose")}
    on_dev = Policy.load(tmp_path / "dev" / "policy", device=device)
    on_cpu = Policy.load(tmp_path / "dev" / "policy", device="cpu")
    assert next(on_dev.model.parameters()).device.type == resolve_device(device).type
    a, b = on_dev.act(obs), on_cpu.act(obs)
    assert isinstance(a, np.ndarray) and a.shape == b.shape and np.isfinite(a).all()
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_policy_training_names_a_missing_device(tmp_path, tiny_buffer):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present: nothing is missing")
    from tacdex.policy import method_config, train

    with pytest.raises(InputError, match="device 'cuda:0': torch sees no CUDA device"):
        train(method_config("dp", TINY + ["train.device=cuda:0"]), tiny_buffer, tmp_path / "o", progress=False)
    assert not (tmp_path / "o" / "latest.pt").exists()
