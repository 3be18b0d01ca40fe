"""The DINOv2 vision backbone from a local transformers directory (no hub access): weights
load as saved, the backbone is frozen unless fine-tuned, and a policy with it trains,
saves and acts. A small random Dinov2Model stands in for the real weights."""
from __future__ import annotations

import numpy as np
import pytest
import torch

transformers = pytest.importorskip("transformers")

from tacdex.data.synthetic import synthetic_buffer  # noqa: E402
from tacdex.policy import Policy, build_model, method_config, train  # noqa: E402

TINY = ["train.threads=1", "train.batch_size=4", "train.lr_warmup_steps=1", "vision.image_size=(32,32)",
        "vision.crop_size=(28,28)", "vision.feature_dim=16", "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16",
        "diffusion.num_inference_steps=2"]


@pytest.fixture(scope="module")
def dinov2_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("dinov2")
    cfg = transformers.Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                                    patch_size=14, image_size=28)
    torch.manual_seed(0)
    transformers.Dinov2Model(cfg).save_pretrained(d)
    return d


def _cfg(path, *extra):
    return method_config("dp", TINY + ["vision.backbone=dinov2", f"vision.dinov2_path={path}", *extra])


def test_weights_come_from_the_directory(dinov2_dir):
    saved = transformers.Dinov2Model.from_pretrained(dinov2_dir, local_files_only=True).state_dict()
    vision = build_model(_cfg(dinov2_dir)).obs_encoder.vision
    mine = vision.model.state_dict() if hasattr(vision, "model") else next(m for m in vision.modules() if hasattr(m, "model")).model.state_dict()
    assert saved.keys() == mine.keys()
    assert all(torch.equal(saved[k], mine[k]) for k in saved)


@pytest.mark.parametrize("finetune", [False, True])
def test_frozen_unless_finetuned(dinov2_dir, finetune):
    model = build_model(_cfg(dinov2_dir, f"vision.dinov2_finetune={finetune}"))
    backbone = [p for n, p in model.named_parameters() if ".model." in n]
    assert backbone and all(p.requires_grad == finetune for p in backbone)
    img = torch.randint(0, 255, (3, 3, 28, 28), dtype=torch.uint8)
    f = model.obs_encoder.vision(img)
    assert f.shape == (3, 16) and torch.isfinite(f).all()


def test_policy_with_dinov2_trains_and_acts(dinov2_dir, tmp_path):
    buf = synthetic_buffer(2, 12, image_size=(32, 32), seed=1)
    train(_cfg(dinov2_dir, "train.num_steps=2"), buf, tmp_path, progress=False)
    pol = Policy.load(tmp_path / "policy", seed=0)
    ep = buf.get_episode(0)
    a = pol.act({k: ep[k][0] for k in ("image", "joints", "raw_force", "arm_pose")})
    assert a.shape == (23,) and np.isfinite(a).all()


def test_missing_directory_names_the_option(tmp_path):
    with pytest.raises(FileNotFoundError, match="vision.dinov2_path"):
        build_model(_cfg(tmp_path / "absent"))
