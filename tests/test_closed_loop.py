"""`python -m tacdex.experiments.closed_loop`, the runner that made most of results/: one
configuration trained on a demonstration set, then judged in closed loop by the bench's own
evaluation (`tacdex.bench.rollout`), with the files each result README reads."""
from __future__ import annotations

import json

import pytest

from tacdex.bench import rollout
from tacdex.data.synthetic import synthetic_buffer
from tacdex.errors import MissingInputError
from tacdex.experiments import closed_loop

STEP_LIMIT = 6  # control steps per episode: the runner's evaluation, not the task, is under test
TINY = ["unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=2", "train.lr_warmup_steps=1"]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("closed_loop") / "demos.zarr"
    synthetic_buffer(2, 12, image_size=(32, 32), seed=3, path=path)
    return path


@pytest.fixture(autouse=True)
def short_episodes(monkeypatch):
    make_env = rollout.make_env
    monkeypatch.setattr(rollout, "make_env", lambda task, variant, step_limit: make_env(task, variant, STEP_LIMIT))


def run(demos, out, *extra: str) -> None:
    sets = [flag for s in TINY for flag in ("--set", s)]
    closed_loop.main(["--task", "open_box", "--data", str(demos), "--method", "dp-proprio", "--out", str(out), "--steps", "2",
                      "--batch", "4", "--episodes", "2", "--workers", "1", "--threads", "1", *sets, *extra])


def outcomes(record: dict) -> list[tuple]:
    return [(e["seed"], e["success"], e["cause"], e["steps"]) for e in record["episodes"]]


def test_trains_evaluates_and_evaluates_again_from_the_saved_run(demos, tmp_path):
    out = tmp_path / "run"
    run(demos, out)
    for f in ("policy/model.safetensors", "policy/config.json", "config.json", "metrics.json"):
        assert (out / f).is_file(), f
    assert json.loads((out / "metrics.json").read_text())["step"] == 2

    record = json.loads((out / "eval0.json").read_text())  # the bench's result record, as in its eval/
    assert record["n"] == 2 and [e["seed"] for e in record["episodes"]] == [100_000, 100_001]  # the bench's held-out seeds
    assert all(0 < e["steps"] <= STEP_LIMIT for e in record["episodes"])
    assert record["job"]["policy"] == str(out / "policy") and record["job"]["label"] == "dp-proprio"

    summary = json.loads((out / "closed_loop.json").read_text())
    assert set(summary) == {"method", "ablation", "task", "successes", "n", "causes", "set", "steps", "jobs"}
    assert (summary["method"], summary["task"], summary["ablation"], summary["steps"]) == ("dp-proprio", "open_box", None, 2)
    assert summary["n"] == 2 and sum(summary["causes"].values()) == 2
    assert summary["successes"] == record["successes"] == summary["causes"].get("success", 0)
    assert summary["set"] == TINY and [j["seeds"] for j in summary["jobs"]] == [[100_000, 100_001]]

    # --eval-only: no training; the saved policy, judged again on the same seeds, acts the same
    trained = (out / "metrics.json").read_text()
    run(demos, out, "--eval-only")
    assert (out / "metrics.json").read_text() == trained
    assert outcomes(json.loads((out / "eval0.json").read_text())) == outcomes(record)

    # on other seeds, beside the plain results and tagged by the first seed
    run(demos, out, "--eval-only", "--eval-seed", "7")
    again = json.loads((out / "closed_loop@7.json").read_text())
    assert again["n"] == 2 and [j["seeds"] for j in again["jobs"]] == [[7, 8]]
    assert [e["seed"] for e in json.loads((out / "eval0@7.json").read_text())["episodes"]] == [7, 8]
    assert json.loads((out / "closed_loop.json").read_text()) == summary


def test_eval_only_without_a_trained_run_says_so_before_evaluating(demos, tmp_path):
    with pytest.raises(MissingInputError, match="holds no trained policy"):
        run(demos, tmp_path / "nothing", "--eval-only")
    assert not (tmp_path / "nothing").exists()
