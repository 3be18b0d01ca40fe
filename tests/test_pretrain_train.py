"""The pretraining loop: a short run beats the trivial predictors on held-out episodes,
resume after a kill gives the same state, the CLI writes its outputs, 2-process DDP."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import tacdex
from tacdex.pretrain.config import PretrainConfig
from tacdex.pretrain.data import build_cache
from tacdex.pretrain.synthetic import synthetic_episodes
from tacdex.pretrain.train import pretrain

HAND = tacdex.load_hand()

torch.set_num_threads(1)  # the machine is shared: one thread avoids OpenMP oversubscription stalls
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def play(tmp_path_factory):
    d = tmp_path_factory.mktemp("play")
    return build_cache(synthetic_episodes(24, 250, seed=11, hand=HAND), d / "cache", hand=HAND, progress=False)


def small_cfg(**over) -> PretrainConfig:
    cfg = PretrainConfig()
    cfg.model.channels = 8          # 4 heads x 8: a small encoder for tests
    cfg.optim.batch_size = 64
    cfg.optim.steps = 40
    cfg.run.eval_every = cfg.run.save_every = 20
    cfg.run.log_every = 5
    cfg.run.progress = False
    cfg.objective.mask_rate = 0.05
    cfg.data.val_fraction = 0.25
    cfg.override([f"{k}={json.dumps(v)}" for k, v in over.items()])
    return cfg


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_short_run_beats_trivial_predictors_on_held_out_episodes(play, tmp_path, precision):
    """100 steps of batch 64 (a small encoder, 4 heads x 8). Margins on 6 held-out episodes,
    raw units: masked local-force RMSE <= 0.8 x that of predicting each taxel's training
    mean, net-force RMSE <= 0.8 x that of predicting the training-mean net force.

    Settings that differ from the published ones, and why: on this synthetic play data the
    net-force MSE (~10^2 in feature units) is ~10^3 times the local-force MSE, so with the
    published 1:1 weights its gradient (which also flows into the substituted
    reconstructions) swamps the local term within a few hundred steps: the test weights
    it 0.05. The rotation augmentation is off: it slows net-force learning beyond a short
    run. Mask rate 0.05 so a short run sees enough masked nodes. The bf16 option (autocast
    of the net-force head) must meet the same margins."""
    cfg = small_cfg(**{"optim.steps": 100, "run.eval_every": 50, "run.save_every": 50,
                       "objective.nf_weight": 0.05, "augment.rotation": False, "optim.precision": precision})
    m = pretrain(cfg, play, tmp_path, hand=HAND)
    assert m["data"]["val_episodes"] == 6
    best = m["best"]
    assert best["lf_rmse_raw"] <= 0.8 * best["lf_rmse_raw_taxel_mean"], best
    assert best["nf_rmse_raw"] <= 0.8 * best["nf_rmse_raw_train_mean"], best
    assert best["masked_nodes"] > 500


def test_bf16_on_a_cpu_without_it_warns(play, tmp_path, monkeypatch):
    """bf16 on a CPU that emulates it (about 20x slower than fp32 on an AVX2 EPYC) says so."""
    from tacdex import runtime

    monkeypatch.setattr(runtime, "cpu_bf16_native", lambda: False)
    cfg = small_cfg(**{"optim.steps": 1, "run.eval_every": 1, "run.save_every": 1, "optim.precision": "bf16"})
    with pytest.warns(RuntimeWarning, match="without native bfloat16.*use fp32"):
        pretrain(cfg, play, tmp_path, hand=HAND)


def test_training_reduces_the_loss(play, tmp_path):
    m = pretrain(small_cfg(**{"optim.steps": 30, "run.eval_every": 30, "run.save_every": 30}), play, tmp_path, hand=HAND)
    tr = m["history"]["train"]
    assert tr[-1]["loss"] < tr[0]["loss"]


def _state(path):
    return torch.load(path, map_location="cpu", weights_only=True)  # checkpoints hold only plain values


def test_resume_after_kill_gives_the_same_state(play, tmp_path):
    cfg = small_cfg(**{"optim.steps": 12, "run.eval_every": 6, "run.save_every": 6})
    pretrain(cfg, play, tmp_path / "straight", hand=HAND)
    pretrain(cfg, play, tmp_path / "killed", hand=HAND, max_steps=6)  # "killed" after step 6's checkpoint
    assert _state(tmp_path / "killed" / "last.pt")["step"] == 6
    pretrain(cfg, play, tmp_path / "killed", hand=HAND)  # resumes from last.pt
    a, b = _state(tmp_path / "straight" / "last.pt"), _state(tmp_path / "killed" / "last.pt")
    assert a["step"] == b["step"] == 12
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert torch.equal(a["rng"][0], b["rng"][0])
    assert a["history"]["eval"] == b["history"]["eval"]


def test_ablations_and_best_checkpoint_loads_into_the_policy_encoder(play, tmp_path):
    from tacdex.models import build_tactile_encoder, load_official_encoder, load_pretrained
    for objective in ("lf", "nf"):
        m = pretrain(small_cfg(**{"objective.objective": objective, "optim.steps": 6, "run.eval_every": 6,
                                  "run.save_every": 6}), play, tmp_path / objective, hand=HAND)
        assert ("nf_rmse_raw" in m["best"]) == (objective == "nf")
        assert ("lf_rmse_raw" in m["best"]) == (objective == "lf")
    enc = build_tactile_encoder("ours", channels=8)
    load_pretrained(enc, tmp_path / "nf" / "best.pt")
    ck = _state(tmp_path / "nf" / "best.pt")
    for k, v in ck["encoder"].items():
        assert torch.equal(enc.gat.state_dict()[k], v), k
    # the encoder directory (safetensors beside config.json), the run directory and its
    # model.safetensors give the same weights
    for given in ("nf/encoder", "nf", "nf/encoder/model.safetensors"):
        from_dir = load_pretrained(build_tactile_encoder("ours", channels=8), tmp_path / given)
        for k, v in ck["encoder"].items():
            assert torch.equal(from_dir.gat.state_dict()[k], v), (given, k)
    assert json.loads((tmp_path / "nf" / "encoder" / "config.json").read_text())["feature"] == "canonical"
    with pytest.raises(ValueError, match="was pretrained on 'canonical' features"):
        load_pretrained(build_tactile_encoder("gnn", channels=8), tmp_path / "nf" / "encoder")
    off = load_official_encoder(tmp_path / "nf" / "best_encoder_official.pt")
    x = torch.from_numpy(play.array("canonical")[:4].copy())
    with torch.no_grad():
        torch.testing.assert_close(off(x), enc.gat(x))


def test_cli_writes_outputs(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "tacdex.cli", "pretrain", "--synthetic", "4", "--synthetic-frames", "80",
           "--out", str(out), "--steps", "6", "--batch-size", "32", "--eval-every", "3", "--threads", "1",
           "--set", "model.channels=8", "--set", "objective.mask_rate=0.05", "--no-progress"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    for f in ("config.json", "metrics.json", "loss_curve.png", "last.pt", "best.pt", "best_encoder_official.pt",
              "encoder/model.safetensors", "encoder/config.json"):
        assert (out / f).exists(), f
    assert (out / "loss_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["model"]["channels"] == 8 and cfg["optim"]["steps"] == 6
    assert _state(out / "last.pt")["config"] == cfg
    m = json.loads((out / "metrics.json").read_text())
    assert m["step"] == 6 and len(m["history"]["eval"]) == 2
    bad = subprocess.run(cmd[:-1] + ["--set", "optim.nope=1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "tacdex: error: unknown config key 'optim.nope'" in bad.stderr
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)  # a run is there: refused
    assert again.returncode == 2 and "already holds a run" in again.stderr and "Traceback" not in again.stderr


@pytest.mark.slow
def test_ddp_two_cpu_processes_gloo(tmp_path):
    torchrun = Path(sys.executable).with_name("torchrun")
    out = tmp_path / "ddp"
    cmd = [str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "tacdex.pretrain.cli",
           "--synthetic", "4", "--synthetic-frames", "80", "--out", str(out), "--steps", "6", "--batch-size", "32",
           "--eval-every", "3", "--threads", "1", "--set", "model.channels=8", "--set", "objective.mask_rate=0.05",
           "--no-progress"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    m = json.loads((out / "metrics.json").read_text())
    assert m["world_size"] == 2 and m["step"] == 6 and m["ddp_params_in_sync"] is True
    ck = _state(out / "last.pt")
    assert ck["world_size"] == 2 and len(ck["rng"]) == 2
    # a finished DDP run: refused without --resume, or with other settings; resumed with its own
    # (--steps 8 in place of 6: a --set optim.steps=8 beside --steps 6 is refused before the run is looked at)
    longer = ["8" if before == "--steps" else word for before, word in zip([None, *cmd], cmd)]
    r2 = subprocess.run(longer + ["--resume"], capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    # each rank exits with status 2 and the one-line error; torchrun itself then reports the
    # failed child its own way (status 1, its traceback)
    assert r2.returncode != 0 and "tacdex: error:" in r2.stderr and "optim.steps: 6 saved, 8 now" in r2.stderr, \
        r2.stderr[-3000:]
    r3 = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert r3.returncode == 0 and "resumed from step 6; already finished" in r3.stdout, r3.stderr[-3000:]
