"""Bad files and flags end a `tacdex` command with one line, `tacdex: error: ...` naming the
file or flag and the problem, and exit status 2: never a traceback, and never a run on
silently wrong data (a deleted zarr chunk reads as zeros unless it is detected)."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from tacdex.cli import main

from conftest import as_sets

torch.set_num_threads(1)


def error_of(capsys, *argv) -> str:
    capsys.readouterr()
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tacdex: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


# -- pretraining inputs ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mcap(tmp_path_factory) -> Path:
    """One short simulated play log (a real MCAP file)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tacdex.sim.play import PlayConfig, generate

    d = tmp_path_factory.mktemp("play")
    return generate(d, 1, seed=0, cfg=PlayConfig(steps=20), progress=False)[0]


def _pretrain(capsys, data: Path, out: Path) -> str:
    return error_of(capsys, "pretrain", "--data", data, "--out", out, "--steps", "2", "--batch-size", "8",
                    "--threads", "1", "--set", "model.channels=8", "--no-progress")


def test_pretraining_on_bad_inputs(tmp_path, capsys, mcap):
    out = tmp_path / "out"
    assert f"play data {tmp_path / 'missing'} does not exist" in _pretrain(capsys, tmp_path / "missing", out)
    (tmp_path / "empty_dir").mkdir()
    assert "no episode files" in _pretrain(capsys, tmp_path / "empty_dir", out)

    cases = {"zero.mcap": b"", "text.mcap": b"not a log\n", "head.mcap": mcap.read_bytes()[:40],
             "bad.npz": None}
    for name, content in cases.items():
        d = tmp_path / name.split(".")[0]
        d.mkdir()
        f = d / name
        if content is None:
            np.savez(f, something=np.zeros(3))  # an npz without joints and raw forces
        else:
            f.write_bytes(content)
        err = _pretrain(capsys, d, out)
        assert str(f) in err, err
    assert "empty file" in _pretrain(capsys, tmp_path / "zero", out)
    assert "not an MCAP file" in _pretrain(capsys, tmp_path / "text", out)
    assert "needs joints (or hand_joints) and raw_force" in _pretrain(capsys, tmp_path / "bad", out)
    # nothing trained: no checkpoint in the output directory
    assert not (out / "last.pt").exists()


def test_pretraining_with_a_zero_step_count_is_refused_in_one_line(tmp_path, capsys, mcap):
    # (it ended in a ZeroDivisionError traceback at the first step: issue 35)
    d = tmp_path / "play"
    d.mkdir()
    (d / "play.mcap").write_bytes(mcap.read_bytes())
    for method in ("force", "byol"):
        err = error_of(capsys, "pretrain", "--method", method, "--data", d, "--out", tmp_path / method, "--steps", "2",
                       "--batch-size", "8", "--threads", "1", "--eval-every", "0", "--no-progress")
        assert "eval_every must be >= 1 (a step count), got 0" in err, err


def test_pretraining_on_a_log_cut_mid_file_never_tracebacks(tmp_path, capsys, mcap):
    """A log cut in the middle may be read up to its last complete chunk (with a warning) or
    refused; either way no traceback, and a refusal names the file."""
    d = tmp_path / "cut"
    d.mkdir()
    f = d / "cut.mcap"
    data = mcap.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    rc = main(["pretrain", "--data", str(d), "--out", str(tmp_path / "out"), "--steps", "2", "--batch-size", "8",
               "--threads", "1", "--set", "model.channels=8", "--no-progress"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert rc == 0 or (rc == 2 and str(f) in err and err.count("tacdex: error:") == 1), (rc, err)


def test_damaged_play_cache(tmp_path, capsys):
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "meta.json").write_text("{not json")
    (cache / "canonical.npy").write_bytes(b"")
    err = _pretrain(capsys, cache, tmp_path / "out")
    assert str(cache / "meta.json") in err and "damaged play data cache" in err


# -- replay buffers ------------------------------------------------------------------------------
TINY = ["train.threads=1", "train.batch_size=8", "train.num_steps=2", "vision.image_size=(32,32)",
        "vision.crop_size=(28,28)", "vision.widths=(8,16)", "vision.feature_dim=16", "unet.down_dims=(16,32)",
        "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4"]


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    from tacdex.data.replay_buffer import ReplayBuffer
    from tacdex.data.synthetic import synthetic_buffer

    path = tmp_path_factory.mktemp("demos") / "demos.zarr"
    mem = synthetic_buffer(2, 12, image_size=(32, 32), seed=3)
    ReplayBuffer.from_episodes([mem.get_episode(i) for i in range(mem.n_episodes)], path)
    return path


def _damaged(demos: Path, tmp_path: Path, how) -> Path:
    p = tmp_path / "damaged.zarr"
    shutil.copytree(demos, p)
    how(p)
    return p


def _train(capsys, data: Path, out: Path) -> str:
    return error_of(capsys, "train", "--data", data, "--method", "dp", "--out", out, "--no-progress", *as_sets(TINY))


def _set_ends(ends):
    def how(p):
        zarr.open_group(str(p), mode="r+")["meta"]["episode_ends"][:] = ends
    return how


@pytest.mark.parametrize("case, damage, expected", [
    ("deleted chunk", lambda p: os.remove(p / "data" / "action" / "0.0"), "data/action: 1 of 1 chunks are missing"),
    ("garbage chunk", lambda p: (p / "data" / "joints" / "0.0").write_bytes(b"garbage" * 20),
     "data/joints: the chunk holding rows 0-23 does not decode"),
    ("ends not increasing", _set_ends([12, 11]), "meta/episode_ends: episode ends must be positive and increasing; "
                                                 "entry 1 is 11 after 12"),
    ("ends past the data", _set_ends([12, 30]), "data/action: 24 steps, but episode_ends ends at 30"),
    ("not a zarr group", lambda p: os.remove(p / ".zgroup"), "is not a replay buffer (not a zarr group"),
])
def test_training_on_a_damaged_replay_buffer(tmp_path, capsys, demos, case, damage, expected):
    data = _damaged(demos, tmp_path, damage)
    err = _train(capsys, data, tmp_path / "out")
    assert str(data) in err and expected in err, err
    assert not (tmp_path / "out" / "latest.pt").exists()


def test_exporting_a_buffer_with_a_deleted_chunk_is_refused(tmp_path, capsys, demos):
    data = _damaged(demos, tmp_path, lambda p: os.remove(p / "data" / "raw_force" / "0.0.0"))
    err = error_of(capsys, "export-lerobot", "--data", data, "--out", tmp_path / "ds")
    assert "data/raw_force: 1 of 1 chunks are missing" in err, err
    assert not (tmp_path / "ds").exists()


def test_a_damaged_checkpoint_on_resume(tmp_path, capsys, demos):
    out = tmp_path / "run"
    argv = ["train", "--data", demos, "--method", "dp", "--out", out, "--no-progress", *as_sets(TINY)]
    assert main([str(a) for a in argv]) == 0
    latest = out / "latest.pt"
    latest.write_bytes(latest.read_bytes()[:1000])  # cut, as a full disk would leave it
    err = error_of(capsys, *argv, "--resume")
    assert f"{latest}: unreadable checkpoint" in err, err


# -- simulator flags -------------------------------------------------------------------------------
@pytest.mark.parametrize("flags, expected", [
    (["--steps", "0"], "--steps 0"),
    (["--hz", "0"], "--hz 0.0"),
    (["--width", "0", "--camera"], "--width 0"),
    (["--height", "-1"], "--height -1"),
])
def test_sim_play_flags(tmp_path, capsys, flags, expected):
    err = error_of(capsys, "sim", "play", "--episodes", "1", "--out", tmp_path / "play", "--no-progress", *flags)
    assert expected in err, err
    assert not (tmp_path / "play").exists()  # refused before anything is written


def test_training_refuses_a_missing_pretrained_file_or_data_before_loading(tmp_path, capsys):
    missing = tmp_path / "runs" / "pre" / "best.pt"
    err = error_of(capsys, "train", "--data", tmp_path / "no_data", "--method", "ours", "--pretrained", missing,
                   "--out", tmp_path / "out", "--no-progress")
    assert f"--pretrained {missing}: no such file" in err and "tacdex pretrain" in err, err
    (tmp_path / "enc.pt").write_bytes(b"")
    err = error_of(capsys, "train", "--data", tmp_path / "no_data", "--method", "ours", "--pretrained", tmp_path / "enc.pt",
                   "--out", tmp_path / "out", "--no-progress")
    assert f"--data {tmp_path / 'no_data'}: no such file or directory" in err, err
