"""Opening a file from someone else runs nothing in it (issue 37): policies and pretrained
encoders are safetensors beside a config.json; every .pt file tacdex opens (a policy of an
earlier run, a pretraining or training checkpoint) is read with torch.load(weights_only=True).

Each kind of file is built here with an object whose unpickling would create a marker file,
opened through every public path, and must give one clear error naming the file and what it
held, and no marker. A last test reads the package's source for any unpickling call."""
from __future__ import annotations

import ast
import os
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from tacdex import runstate
from tacdex.cli import main
from tacdex.data.synthetic import synthetic_buffer
from tacdex.errors import InputError
from tacdex.policy import Policy, method_config, train
from tacdex.policy.train import CHECKPOINT_FORMAT, POLICY_FORMAT
from tacdex.pretrain.train import CKPT_FORMAT

from conftest import as_sets
from test_cli_errors import demos, error_of  # noqa: F401 - demos: the tiny replay buffer fixture
from test_policy_train import TINY

torch.set_num_threads(1)
PACKAGE = Path(__file__).resolve().parents[1] / "python" / "tacdex"


class OpensAFile:
    """Unpickled, it calls open(marker, "w"): the file appears if anything in it runs."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


class RunsAShellCommand:
    """Unpickled, it runs `touch marker` through os.system."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture
def marker(tmp_path) -> Path:
    m = tmp_path / "MARKER"
    yield m
    assert not m.exists(), "code inside an untrusted file ran"


def _malicious(kind: str, path: Path, marker: Path, payload=OpensAFile) -> Path:
    """A file of `kind` as tacdex writes it, with the code-running object where a value belongs."""
    evil = payload(marker)
    content = {
        "policy": {"format": POLICY_FORMAT, "config": {"method": "dp"}, "state_dict": {"w": evil}, "step": 1},
        "encoder": {"format": CKPT_FORMAT, "feature": "canonical", "encoder": {"w": torch.zeros(1)}, "best": evil},
        "checkpoint": {"format": CHECKPOINT_FORMAT, "step": 1, "config": {}, "rng": [{"numpy": evil}]},
    }[kind]
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(content, path)
    return path


def _assert_refused(message: str, path: Path, found: str = "open") -> None:
    assert str(path) in message and "refused" in message and found in message and "\n" not in message, message


@pytest.mark.parametrize("payload, found", [(OpensAFile, "open"), (RunsAShellCommand, "system")])
def test_the_malicious_files_are_real(tmp_path, payload, found):
    """The files these tests build do run their code when unpickled the unsafe way (so a
    missing marker below means the loader refused them, not that they were harmless)."""
    for kind in ("policy", "encoder", "checkpoint"):
        m = tmp_path / f"ran_{kind}"
        f = _malicious(kind, tmp_path / f"{kind}.pt", m, payload)
        torch.load(f, weights_only=False)  # the unsafe way: only here, on the test's own file
        assert m.exists(), kind
        with pytest.raises(InputError) as e:
            runstate.load_torch_file(f, kind)
        _assert_refused(str(e.value), f, found)


@pytest.mark.parametrize("payload", [OpensAFile, RunsAShellCommand])
def test_policy_load_refuses_a_malicious_policy(tmp_path, marker, payload):
    policy = _malicious("policy", tmp_path / "shared" / "policy.pt", marker, payload)
    ckpt = _malicious("checkpoint", tmp_path / "run" / "latest.pt", marker, payload)
    for given, path in ((policy, policy), (policy.parent, policy), (ckpt, ckpt)):
        with pytest.raises(InputError) as e:
            Policy.load(given)
        _assert_refused(str(e.value), path, "system" if payload is RunsAShellCommand else "open")


def test_a_pickle_named_model_safetensors_is_refused(tmp_path, marker):
    """A policy directory whose model.safetensors is a pickle in disguise: not read as one."""
    d = tmp_path / "policy"
    _malicious("policy", d / runstate.MODEL_FILE, marker)
    (d / runstate.CONFIG_FILE).write_text("{}")
    for given in (d, d / runstate.MODEL_FILE, tmp_path):
        with pytest.raises(InputError, match=f"{d / runstate.MODEL_FILE}: not a safetensors file"):
            Policy.load(given)


def test_deploy_refuses_a_malicious_policy(tmp_path, capsys, marker):
    policy = _malicious("policy", tmp_path / "policy.pt", marker)
    err = error_of(capsys, "deploy", "--policy", policy, "--rig", "sim", "--task", "flip", "--out", tmp_path / "r.mcap",
                   "--max-steps", "2", "--no-keys")
    _assert_refused(err, policy)
    assert not (tmp_path / "r.mcap").exists()


def test_view_rollout_refuses_a_malicious_policy(tmp_path, capsys, marker, monkeypatch):
    monkeypatch.chdir(tmp_path)
    policy = _malicious("policy", tmp_path / "policy.pt", marker)
    err = error_of(capsys, "view", "--rollout", policy, "--task", "flip", "--step-limit", "2",
                   "--save", tmp_path / "r.rrd")
    _assert_refused(err, policy)
    assert not list(tmp_path.glob("*.mcap")) and not (tmp_path / "r.rrd").exists()


def test_train_resume_refuses_a_malicious_checkpoint(tmp_path, capsys, marker, demos):  # noqa: F811
    out = tmp_path / "run"
    latest = _malicious("checkpoint", out / "latest.pt", marker)
    for resume in (["--resume"], []):  # without --resume the directory is read too, to refuse it
        err = error_of(capsys, "train", "--data", demos, "--method", "dp", "--out", out, "--no-progress",
                       *resume, *as_sets(TINY))
        _assert_refused(err, latest)


def test_pretrain_resume_refuses_a_malicious_checkpoint(tmp_path, marker):
    from tacdex.pretrain.config import PretrainConfig
    from tacdex.pretrain.train import pretrain

    last = _malicious("checkpoint", tmp_path / "run" / "last.pt", marker)
    with pytest.raises(InputError) as e:
        pretrain(PretrainConfig(), tmp_path / "no data: refused before it is read", tmp_path / "run", resume=True)
    _assert_refused(str(e.value), last)


def test_train_pretrained_refuses_a_malicious_encoder(tmp_path, capsys, marker, demos):  # noqa: F811
    enc = _malicious("encoder", tmp_path / "pre" / "best.pt", marker)
    disguised = tmp_path / "pre2" / "encoder"  # an encoder directory whose weights are a pickle
    _malicious("encoder", disguised / runstate.MODEL_FILE, marker)
    (disguised / runstate.CONFIG_FILE).write_text('{"feature": "canonical"}')
    for given, expected in ((enc, None), (disguised, f"{disguised / runstate.MODEL_FILE}: not a safetensors file")):
        out = tmp_path / f"run_{given.parent.name}"
        err = error_of(capsys, "train", "--data", demos, "--method", "ours", "--pretrained", given, "--out", out,
                       "--no-progress", *as_sets(TINY + ["train.num_steps=1"]))
        if expected is None:
            _assert_refused(err, enc)
        else:
            assert expected in err, err
        assert not (out / "latest.pt").exists()


# -- what tacdex writes opens safely, and what earlier runs wrote still opens ---------------------
def test_a_policy_of_an_earlier_run_still_opens(tmp_path):
    """policy.pt and latest.pt as tacdex wrote them before safetensors (numpy's RNG state as a
    tuple with an ndarray) open with weights_only=True, give the same actions as the new
    policy directory, and a run resumed from the old checkpoint ends bit for bit as one never
    interrupted."""
    buf = synthetic_buffer(2, 12, image_size=(32, 32), seed=3)
    cfg = method_config("dp", TINY + ["train.num_steps=4", "train.checkpoint_every=2"])
    full = train(cfg, buf, tmp_path / "full", progress=False)
    train(cfg, buf, tmp_path / "part", progress=False, max_steps=2)
    latest = tmp_path / "part" / "latest.pt"
    ck = torch.load(latest, weights_only=True)
    for rng in ck["rng"]:  # the layout of earlier checkpoints: np.random.get_state()'s tuple
        s = rng["numpy"]
        rng["numpy"] = (s["bit_generator"], np.asarray(s["state"]["key"], dtype=np.uint32), s["state"]["pos"],
                        s["has_gauss"], s["gauss"])
    torch.save(ck, latest)
    old_policy = tmp_path / "old" / "policy.pt"
    old_policy.parent.mkdir()
    weights = load_file(tmp_path / "part" / "policy" / runstate.MODEL_FILE)  # the EMA weights at step 2
    torch.save({"format": POLICY_FORMAT, "config": cfg.to_dict(), "state_dict": weights, "step": 2}, old_policy)

    obs = {k: v[0] for k, v in buf.get_episode(0).items() if k in ("image", "joints", "raw_force", "arm_pose")}
    actions = [Policy.load(p, seed=5, jit=False).act(obs) for p in (old_policy, old_policy.parent, latest,
                                                                     tmp_path / "part" / "policy")]
    for a in actions[1:]:
        np.testing.assert_array_equal(actions[0], a)

    resumed = train(cfg, buf, tmp_path / "part", progress=False, resume=True)
    a, b = full["model"].state_dict(), resumed["model"].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert isinstance(torch.load(latest, weights_only=True)["rng"][0]["numpy"], dict)  # saved anew in plain types


# -- the package's source ------------------------------------------------------------------------
def _unpickling_calls(source: str, filename: str) -> list[str]:
    """Calls that would unpickle a file: torch.load without weights_only=True, pickle/dill/
    joblib loads and Unpicklers, np.load with allow_pickle other than False."""
    found = []
    tree = ast.parse(source, filename)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in ("torch", "pickle", "_pickle", "dill", "joblib", "numpy"):
            bad = [a.name for a in node.names if a.name in ("load", "loads", "Unpickler")]
            if bad:
                found.append(f"{filename}:{node.lineno}: from {node.module} import {', '.join(bad)}")
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
            continue
        name, owner = node.func.attr, ast.unparse(node.func.value)
        # a flag counts only as a literal: a computed one may be False
        flags = {k.arg: k.value.value if isinstance(k.value, ast.Constant) else "computed" for k in node.keywords}
        where = f"{filename}:{node.lineno}: {ast.unparse(node)[:100]}"
        if owner == "torch" and name == "load" and flags.get("weights_only") is not True:
            found.append(where)
        elif owner in ("pickle", "_pickle", "cPickle", "dill", "joblib") and name in ("load", "loads", "Unpickler"):
            found.append(where)
        elif owner in ("np", "numpy") and name == "load" and flags.get("allow_pickle", False) is not False:
            found.append(where)
    return found


def test_the_scan_finds_what_it_looks_for():
    bad = ("torch.load(p)\ntorch.load(p, weights_only=False)\ntorch.load(p, weights_only=flag)\npickle.load(f)\n"
           "pickle.loads(b)\nnp.load(p, allow_pickle=True)\nfrom torch import load\n")
    assert len(_unpickling_calls(bad, "x.py")) == 7
    ok = "torch.load(p, map_location='cpu', weights_only=True)\nnp.load(p)\nnp.load(p, allow_pickle=False)\n"
    assert _unpickling_calls(ok, "y.py") == []


def test_the_package_never_unpickles_a_file():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        rel = str(path.relative_to(PACKAGE.parent))
        found += _unpickling_calls(text, rel)
        # the flags themselves, however the call is written
        found += [f"{rel}: {m[0]}" for m in re.finditer(r"weights_only\s*=\s*False|allow_pickle\s*=\s*True", text)]
    assert not found, "tacdex must not unpickle a user's file:\n" + "\n".join(found)


def test_the_published_encoder_opens_through_load_pretrained(reference_dir):
    """The official checkpoint (a plain state dict) reads with weights_only=True."""
    from tacdex.models import build_tactile_encoder, load_official_encoder, load_pretrained

    enc = load_pretrained(build_tactile_encoder("ours"), reference_dir / "3dtacdex_encoder.pt")
    official = load_official_encoder(reference_dir / "3dtacdex_encoder.pt")
    x = torch.randn(2, 120, 12)
    with torch.no_grad():
        torch.testing.assert_close(enc.gat(x), official(x))
