"""Training state (tacdex.runstate): a run SIGKILLed mid-training and resumed with `--resume`
ends at the same step with exactly the state of an uninterrupted run (on CPU with one thread
both training loops are deterministic, and the checkpoint holds every piece of state: model,
optimiser, schedule, EMA, RNG, the losses since the last history record), the killed
process's temporary files are removed, and a directory holding a run is refused without
`--resume` or with other settings."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import tacdex
from tacdex import runstate
from tacdex.cli import main
from tacdex.errors import RunStateError

from conftest import as_sets

HAND = tacdex.load_hand()

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)  # checkpoints hold only plain values


def _kill_after(argv: list[str], out: Path, min_step: int, timeout: float = 240.0) -> int:
    """Run `tacdex ARGV` in a child process, SIGKILL it once its metrics.json reports step >=
    min_step, and return the step of the checkpoint it left."""
    proc = subprocess.Popen([sys.executable, "-m", "tacdex.cli", *argv], cwd=ROOT, env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    try:
        while True:
            if proc.poll() is not None:
                pytest.fail(f"the run ended (rc {proc.returncode}) before it could be killed: {proc.stderr.read()[-2000:]}")
            try:
                step = json.loads((out / "metrics.json").read_text())["step"]
            except (OSError, ValueError):
                step = 0
            if step >= min_step:
                break
            if time.monotonic() > deadline:
                pytest.fail("the run made no checkpoint in time")
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    return proc.pid


def _assert_same(a, b, path: str = "") -> None:
    """Exact equality of nested checkpoint contents (tensors bit for bit)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), path
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b), path
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, sorted(set(a) ^ set(b)))
        for k in a:
            _assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{path}[{i}]")
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), (path, a, b)  # NaN == NaN here


def _plant_stale_temporary(out: Path, name: str, pid: int) -> Path:
    """What a kill in the middle of a save leaves: a partial file under the writer's temporary name."""
    tmp = out / f".{name}.tmp{pid}"
    tmp.write_bytes(b"\0" * (1 << 20))
    return tmp


def _resume(argv: list[str], capsys) -> str:
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 0
    return capsys.readouterr().out


def _no_temporaries(out: Path) -> list[str]:
    return [p.name for p in out.iterdir() if ".tmp" in p.name]


# -- policy training ---------------------------------------------------------------------------
POLICY_TINY = ["train.threads=1", "train.batch_size=8", "train.lr_warmup_steps=2", "vision.image_size=(32,32)",
               "vision.crop_size=(28,28)", "vision.widths=(8,16)", "vision.feature_dim=16", "unet.down_dims=(16,32)",
               "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4"]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from tacdex.data.replay_buffer import ReplayBuffer
    from tacdex.data.synthetic import synthetic_buffer

    path = tmp_path_factory.mktemp("demos") / "demos.zarr"
    mem = synthetic_buffer(2, 12, image_size=(32, 32), seed=3)
    ReplayBuffer.from_episodes([mem.get_episode(i) for i in range(mem.n_episodes)], path)
    return path


def test_policy_training_killed_and_resumed_matches_an_uninterrupted_run(tmp_path, demos, capsys):
    # 30 steps, checkpoints every 5, a history record every 4: a checkpoint falls between two
    # records, so the running loss must be restored too for the histories to match
    total = 30

    def argv(out):
        return ["train", "--data", str(demos), "--method", "dp", "--out", str(out), "--no-progress",
                *as_sets(POLICY_TINY + [f"train.num_steps={total}", "train.checkpoint_every=5", "train.log_every=4"])]

    full, killed = tmp_path / "full", tmp_path / "killed"
    assert main(argv(full)) == 0
    pid = _kill_after(argv(killed), killed, min_step=10)
    at_kill = _load(killed / "latest.pt")["step"]
    assert 10 <= at_kill < total and at_kill % 5 == 0
    latest = (killed / "latest.pt").read_bytes()
    assert main(argv(killed)) == 2  # a run is there: refused without --resume, the run left as it was
    assert "already holds a run" in capsys.readouterr().err and (killed / "latest.pt").read_bytes() == latest

    stale = _plant_stale_temporary(killed, "latest.pt", pid)
    out = _resume(argv(killed), capsys)
    assert f"resumed from step {at_kill} of {total}" in out
    assert not stale.exists() and not _no_temporaries(killed), _no_temporaries(killed)
    a, b = _load(full / "latest.pt"), _load(killed / "latest.pt")
    assert a["step"] == b["step"] == total
    for key in ("model", "ema", "optimizer", "lr_scheduler", "rng", "history", "ema_step", "loss_since_log"):
        _assert_same(a[key], b[key], key)
    _assert_same(load_file(full / "policy" / "model.safetensors"), load_file(killed / "policy" / "model.safetensors"), "policy")
    assert [s for s, _ in b["history"]] == [*range(4, total, 4), total]


# -- pretraining -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def play(tmp_path_factory):
    from tacdex.pretrain.data import build_cache
    from tacdex.pretrain.synthetic import synthetic_episodes

    d = tmp_path_factory.mktemp("play") / "cache"
    build_cache(synthetic_episodes(8, 100, seed=5, hand=HAND), d, hand=HAND, progress=False)
    return d


def _pretrain_argv(data: Path, out: Path, *extra: str) -> list[str]:
    # evaluation and checkpoint every 10 steps, a history record every 3
    return ["pretrain", "--data", str(data), "--out", str(out), "--steps", "30", "--batch-size", "32", "--eval-every",
            "10", "--threads", "1", "--set", "model.channels=8", "--set", "objective.mask_rate=0.05",
            "--set", "run.log_every=3", "--no-progress", *extra]


def test_pretraining_killed_and_resumed_matches_an_uninterrupted_run(tmp_path, play, capsys):
    full, killed = tmp_path / "full", tmp_path / "killed"
    assert main(_pretrain_argv(play, full)) == 0
    pid = _kill_after(_pretrain_argv(play, killed), killed, min_step=10)
    at_kill = _load(killed / "last.pt")["step"]
    assert 10 <= at_kill < 30 and at_kill % 10 == 0
    stale = _plant_stale_temporary(killed, "last.pt", pid)

    out = _resume(_pretrain_argv(play, killed), capsys)
    assert f"resumed from step {at_kill} of 30" in out
    assert not stale.exists() and not _no_temporaries(killed), _no_temporaries(killed)
    a, b = _load(full / "last.pt"), _load(killed / "last.pt")
    assert a["step"] == b["step"] == 30
    for key in ("model", "optimizer", "scheduler", "rng", "history", "best", "loss_since_log"):
        _assert_same(a[key], b[key], key)
    _assert_same(_load(full / "best.pt")["model"], _load(killed / "best.pt")["model"], "best")
    assert [h["step"] for h in b["history"]["train"]] == list(range(3, 31, 3))


def test_pretraining_resume_rule(tmp_path, play, capsys):
    """One run, then: without --resume refused; --resume with other settings refused, naming
    each one with its saved and requested value, config.json left as it was; settings that only
    change how the run executes may differ; --resume into an empty directory is an error."""
    out = tmp_path / "run"
    argv = _pretrain_argv(play, out, "--steps", "4", "--eval-every", "4")  # the later flags win
    assert main(argv) == 0
    config = (out / "config.json").read_text()

    def error(*more):
        assert main([*argv, *more]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("tacdex: error: ") and "\n" not in err, err
        return err

    capsys.readouterr()
    assert "already holds a run (checkpoint last.pt at step 4); pass --resume" in error()
    err = error("--resume", "--lr", "0.002", "--set", "objective.mask_rate=0.1")
    assert "objective.mask_rate: 0.05 saved, 0.1 now" in err and "optim.lr: 0.001 saved, 0.002 now" in err, err
    assert (out / "config.json").read_text() == config
    assert main([*argv, "--resume", "--eval-every", "2", "--set", "run.log_every=1"]) == 0
    assert "resumed from step 4; already finished" in capsys.readouterr().out
    assert "no checkpoint to resume from" in error("--resume", "--out", str(tmp_path / "empty"))


def test_policy_resume_rule_names_the_differences(tmp_path, demos):
    from tacdex.policy import method_config
    from tacdex.policy.train import train

    cfg = method_config("dp", POLICY_TINY + ["train.num_steps=2", "train.checkpoint_every=2"])
    train(cfg, str(demos), tmp_path, progress=False, resume=False)
    with pytest.raises(RunStateError, match="already holds a run"):
        train(cfg, str(demos), tmp_path, progress=False, resume=False)
    other = method_config("dp", POLICY_TINY + ["train.num_steps=2", "train.checkpoint_every=2", "train.lr=0.001"])
    with pytest.raises(RunStateError, match=r"train.lr: 0.0001 saved, 0.001 now"):
        train(other, str(demos), tmp_path, progress=False, resume=True)
    with pytest.raises(RunStateError, match=r"inputs.val_ratio: 0.0 saved, 0.5 now"):
        train(cfg, str(demos), tmp_path, progress=False, resume=True, val_ratio=0.5)
    # how often it logs or saves may change
    relaxed = method_config("dp", POLICY_TINY + ["train.num_steps=2", "train.checkpoint_every=1", "train.log_every=7"])
    assert train(relaxed, str(demos), tmp_path, progress=False, resume=True)["step"] == 2


def test_stale_temporaries_of_dead_processes_only(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    files = {name: tmp_path / name for name in (f".last.pt.tmp{dead_pid}", f".loss_curve.tmp{dead_pid}.png",
                                                f"last.pt.tmp{dead_pid}", f".latest.pt.tmp{os.getpid()}",
                                                "notes.tmp.txt", "last.pt")}
    for p in files.values():
        p.write_text("x")
    cache = tmp_path / f".synthetic_4x80_seed0.tmp{dead_pid}"  # a half-built cache directory
    cache.mkdir()
    (cache / "canonical.bin").write_text("x")
    removed = runstate.remove_stale_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted([cache.name, f".last.pt.tmp{dead_pid}",
                                                      f".loss_curve.tmp{dead_pid}.png", f"last.pt.tmp{dead_pid}"])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f".latest.pt.tmp{os.getpid()}", "notes.tmp.txt", "last.pt"])


def test_a_failed_save_leaves_no_temporary(tmp_path):
    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("cannot pickle")

    with pytest.raises(RuntimeError):
        runstate.atomic_save({"x": Unpicklable()}, tmp_path / "last.pt")
    assert list(tmp_path.iterdir()) == []
