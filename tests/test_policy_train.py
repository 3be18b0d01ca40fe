"""Policy training and inference: artifacts, resume, checkpoint round trip, chunked acting,
overfitting a tiny data set, the CLI."""
import json

import numpy as np
import pytest
import torch

from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import Policy, method_config, train

from conftest import as_sets

torch.set_num_threads(1)

# small sizes so that a step takes milliseconds; the defaults are exercised by the slow tests
TINY = ["train.threads=1", "train.batch_size=8", "train.lr_warmup_steps=2", "train.log_every=1",
        "vision.image_size=(32,32)", "vision.crop_size=(28,28)", "vision.widths=(8,16)", "vision.feature_dim=16",
        "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4"]


@pytest.fixture(scope="module")
def tiny_buffer():
    return synthetic_buffer(2, 12, image_size=(32, 32), seed=3)


def _obs(ep, i):
    return {k: ep[k][i] for k in ("image", "joints", "raw_force", "arm_pose")}


def test_train_writes_artifacts(tmp_path, tiny_buffer):
    cfg = method_config("dp", TINY + ["train.num_steps=4", "train.checkpoint_every=2"])
    r = train(cfg, tiny_buffer, tmp_path, progress=False)
    assert r["step"] == 4 and len(r["history"]) == 4
    assert all(np.isfinite(l) for _, l in r["history"])
    for f in ("latest.pt", "policy/model.safetensors", "policy/config.json", "loss_curve.png", "metrics.json", "config.json",
              "normalizer.json"):
        assert (tmp_path / f).is_file(), f
    assert set(json.loads((tmp_path / "normalizer.json").read_text())) == {"action", "proprio"}
    assert (tmp_path / "loss_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the config as it trained: its inputs listed (the ones its settings turn on)
    assert json.loads((tmp_path / "config.json").read_text()) == cfg.replace(inputs=("image", "proprio")).to_dict()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["step"] == 4 and m["final"] is True
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary files left behind


def test_resume_continues_exactly(tmp_path, tiny_buffer):
    cfg = method_config("dp", TINY + ["train.num_steps=6", "train.checkpoint_every=3"])
    full = train(cfg, tiny_buffer, tmp_path / "full", progress=False)
    part = train(cfg, tiny_buffer, tmp_path / "part", progress=False, max_steps=3)
    assert part["step"] == 3
    resumed = train(cfg, tiny_buffer, tmp_path / "part", progress=False, resume=True)
    assert resumed["step"] == 6
    a, b = full["model"].state_dict(), resumed["model"].state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert [round(l, 6) for _, l in full["history"]] == [round(l, 6) for _, l in resumed["history"]]
    with pytest.raises(ValueError, match="train.num_steps: 6 saved, 7 now"):
        train(method_config("dp", TINY + ["train.num_steps=7"]), tiny_buffer, tmp_path / "part", progress=False, resume=True)
    with pytest.raises(FileNotFoundError):
        train(cfg, tiny_buffer, tmp_path / "nothing", progress=False, resume=True)


def test_a_run_saved_with_retired_options_loads_or_names_them(tmp_path, tiny_buffer):
    # a policy directory and a training checkpoint of an earlier version hold the retired
    # options: at their defaults they load and resume; set otherwise they are refused by name
    from tacdex.config_overrides import RetiredOptionError

    cfg = method_config("dp", TINY + ["train.num_steps=4", "train.checkpoint_every=2"])
    train(cfg, tiny_buffer, tmp_path, progress=False, max_steps=2)
    saved = tmp_path / "policy" / "config.json"
    old = json.loads(saved.read_text())
    old["train"].update(keyframe_boost=0.0, proprio_noise=0.0, feature_dropout=0.0)
    old["tactile"]["frame"] = "hand"
    saved.write_text(json.dumps(old))
    assert Policy.load(tmp_path / "policy").cfg == cfg.replace(inputs=("image", "proprio"))
    old["tactile"]["frame"] = "world"
    saved.write_text(json.dumps(old))
    with pytest.raises(RetiredOptionError, match=r"config.json: tactile.frame='world': this option was retired in session 20 "
                                                 r"\(see results/sort-frame/README.md\)"):
        Policy.load(tmp_path / "policy")
    ckpt = torch.load(tmp_path / "latest.pt", weights_only=True)
    ckpt["config"]["train"].update(keyframe_boost=0.0, proprio_noise=0.0, feature_dropout=0.0)
    torch.save(ckpt, tmp_path / "latest.pt")
    assert train(cfg, tiny_buffer, tmp_path, progress=False, resume=True)["step"] == 4
    ckpt = torch.load(tmp_path / "latest.pt", weights_only=True)
    ckpt["config"]["train"]["keyframe_boost"] = 2.0
    torch.save(ckpt, tmp_path / "latest.pt")
    with pytest.raises(RetiredOptionError, match=r"^train.keyframe_boost=2.0: this option was retired"):
        train(cfg, tiny_buffer, tmp_path, progress=False, resume=True)


def test_checkpoint_round_trip_gives_identical_actions(tmp_path, tiny_buffer):
    cfg = method_config("dp", TINY + ["train.num_steps=3"])
    r = train(cfg, tiny_buffer, tmp_path, progress=False)
    ep = tiny_buffer.get_episode(0)
    p_mem = Policy(r["model"], seed=123)
    p_file = Policy.load(tmp_path / "policy", seed=123)
    p_ckpt = Policy.load(tmp_path / "latest.pt", seed=123)  # the EMA weights of the training checkpoint
    p_other = Policy.load(tmp_path, seed=124)
    a_mem = np.stack([p_mem.act(_obs(ep, i)) for i in range(10)])
    a_file = np.stack([p_file.act(_obs(ep, i)) for i in range(10)])
    a_ckpt = np.stack([p_ckpt.act(_obs(ep, i)) for i in range(10)])
    a_other = np.stack([p_other.act(_obs(ep, i)) for i in range(10)])
    np.testing.assert_array_equal(a_mem, a_file)
    np.testing.assert_array_equal(a_mem, a_ckpt)
    assert not np.allclose(a_mem, a_other)  # the noise seed matters
    # reset() with the same seed replays the same actions
    p_file.reset(123)
    np.testing.assert_array_equal(np.stack([p_file.act(_obs(ep, i)) for i in range(10)]), a_mem)


def test_act_holds_history_and_chunk(tmp_path, tiny_buffer):
    cfg = method_config("dp", TINY + ["train.num_steps=1", "diffusion.n_action_steps=4"])
    r = train(cfg, tiny_buffer, tmp_path, progress=False)
    p = Policy(r["model"])
    ep = tiny_buffer.get_episode(1)
    acts = [p.act(_obs(ep, i)) for i in range(9)]
    assert all(a.shape == (23,) for a in acts)
    assert p.n_inferences == 3  # steps 0, 4, 8
    assert len(p.history) == 2
    np.testing.assert_allclose(np.linalg.norm(np.stack(acts)[:, 3:7], axis=1), 1.0, atol=1e-6)
    # the history holds the two most recent frames
    np.testing.assert_array_equal(p.history[-1]["proprio"].numpy()[7:], ep["joints"][8])
    np.testing.assert_array_equal(p.history[0]["proprio"].numpy()[7:], ep["joints"][7])
    p.reset()
    assert p.n_inferences == 0 and not p.history and not p.actions
    with pytest.raises(KeyError, match="image"):
        p.act({k: v for k, v in _obs(ep, 0).items() if k != "image"})


def _overfit(tmp_path, steps, prediction_type):
    rb = synthetic_buffer(2, 16, image_size=(32, 32))
    cfg = method_config("dp", ["train.threads=1", f"train.num_steps={steps}", f"train.checkpoint_every={steps}",
                               "train.batch_size=32", "train.lr=1e-3", "train.lr_warmup_steps=10", "vision.backbone='none'",
                               "unet.down_dims=(32,64)", "unet.diffusion_step_embed_dim=32",
                               f"diffusion.prediction_type='{prediction_type}'"])
    r = train(cfg, rb, tmp_path, progress=False)
    final = float(np.mean([l for _, l in r["history"][-10:]]))
    p = Policy.load(tmp_path / "policy")
    err = []
    for e in range(2):
        ep = rb.get_episode(e)
        p.reset()
        err += [np.abs(p.act(_obs(ep, i)) - ep["action"][i]) for i in range(16)]
    err = np.stack(err)
    return r["history"][0][1], final, err


def test_overfit_tiny_dataset_fast(tmp_path):
    """2 demonstrations of 16 steps, proprioception only, x0 (`sample`) prediction, which
    memorises fastest: after 300 steps the loss is below 0.02 (from ~0.6) and the policy
    replays the demonstrations within 4 cm (arm position) / 0.06 rad (hand joints) on average.
    (Measured here: loss 0.004, 2.1 cm, 0.029 rad.)"""
    first, final, err = _overfit(tmp_path, 300, "sample")
    assert first > 0.2 and final < 0.02, (first, final)
    assert err[:, :3].mean() < 0.04, err[:, :3].mean()
    assert err[:, 7:].mean() < 0.06, err[:, 7:].mean()


@pytest.mark.slow
def test_overfit_tiny_dataset_epsilon(tmp_path):
    """The published epsilon prediction on the same data memorises much more slowly (the loss at
    small noise levels falls slowly): measured here, 3000 steps take the loss from 1.09 to 0.48.
    Only the loss is asserted; how well it replays the demonstrations at this point was not
    measured (see the fast test for the replay check)."""
    first, final, err = _overfit(tmp_path, 3000, "epsilon")
    assert first > 0.8 and final < 0.6, (first, final)
    assert np.isfinite(err).all()


def test_cli_train_and_resume(tmp_path, tiny_buffer, capsys):
    from tacdex.cli import main
    from tacdex.data.replay_buffer import ReplayBuffer

    data = tmp_path / "demos.zarr"
    rb = ReplayBuffer.create(data)
    for i in range(tiny_buffer.n_episodes):
        rb.add_episode(tiny_buffer.get_episode(i))
    args = ["train", "--data", str(data), "--method", "dp", "--out", str(tmp_path / "run"), "--no-progress",
            *as_sets(TINY + ["train.num_steps=4", "train.checkpoint_every=2"])]
    assert main(args) == 0
    assert Policy.load(tmp_path / "run").cfg.train.num_steps == 4
    capsys.readouterr()
    assert main(args + ["--resume"]) == 0  # already at the last step: nothing to do, still valid
    assert "resumed from step 4; already finished" in capsys.readouterr().out
    latest = (tmp_path / "run" / "latest.pt").read_bytes()
    assert main(args) == 2  # a run is there and --resume was not given: refused, nothing rewritten
    assert "already holds a run (checkpoint latest.pt at step 4); pass --resume" in capsys.readouterr().err
    assert (tmp_path / "run" / "latest.pt").read_bytes() == latest

    def error_of(*argv):
        assert main(list(argv)) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("tacdex: error: ") and "\n" not in err and "Traceback" not in err, err
        return err

    assert "unknown config key 'train.nope'" in error_of("train", "--data", str(data), "--method", "dp", "--out",
                                                          str(tmp_path / "x"), "--set", "train.nope=1")
    assert "pretrained" in error_of("train", "--data", str(data), "--method", "ours", "--out", str(tmp_path / "y"),
                                    "--no-progress", *as_sets(TINY))


def test_camera_precision_bf16_trains_the_camera_in_bf16_and_acts_in_float32(tmp_path, tiny_buffer):
    """train.camera_precision=bf16: in training the camera encoder runs under bf16 autocast
    (its output rounded to bf16's 8 bits, the rest of the model float32); in eval mode, as a
    rollout runs it, float32 to the bit; 'auto' follows the CPU's native bfloat16."""
    from tacdex import runtime
    from tacdex.policy.obs_encoder import camera_autocast

    cfg = method_config("dp", TINY + ["train.num_steps=2", "train.camera_precision=bf16"])
    r = train(cfg, tiny_buffer, tmp_path, progress=False)
    oe = r["model"].obs_encoder
    img = torch.from_numpy(np.ascontiguousarray(tiny_buffer["image"][:4])).permute(0, 3, 1, 2)
    oe.eval()
    torch.manual_seed(0)
    exact = oe.vision(img)
    assert torch.equal(oe.camera_features(img), exact)
    oe.vision.eval()  # the same crop (centre), with autocast as training runs it
    oe.training = True
    mixed = oe.camera_features(img)
    assert mixed.dtype == torch.float32 and not torch.equal(mixed, exact)
    torch.testing.assert_close(mixed, exact, rtol=0.05, atol=0.05 * float(exact.abs().max()))
    assert camera_autocast("auto", torch.device("cpu")) == runtime.cpu_bf16_native()
    assert not camera_autocast("fp32", torch.device("cpu"))
    with pytest.raises(ValueError, match="train.camera_precision must be one of fp32, bf16, auto"):
        method_config("dp", TINY + ["train.camera_precision=fp16"])
