"""One config grammar for every command (tacdex.config_overrides): the same `--set` text gives
the same typed value in `tacdex train`, `tacdex pretrain` (force and BYOL) and `tacdex bench`;
`--print-config` prints what a run would use; unknown keys are one line naming the key and
the valid ones."""
from __future__ import annotations

import json
import re

import pytest

from tacdex.bench.config import BenchConfig
from tacdex.cli import main
from tacdex.config_overrides import apply_overrides, from_dict, parse_value, to_plain
from tacdex.policy.config import PolicyConfig
from tacdex.pretrain.byol import BYOLConfig
from tacdex.pretrain.config import PretrainConfig

# Each command's way in, with keys of its config by the kind of value they hold.
COMMANDS = {
    "train": (["train", "--data", "unused", "--method", "dp", "--out", "unused"],
              {"float": "train.lr", "bool": "train.ema", "none": "tactile.lr", "tuple": "train.betas"}),
    "pretrain": (["pretrain", "--synthetic", "1", "--out", "unused"],
                 {"float": "optim.lr", "bool": "augment.rotation", "none": "data.cache_dir"}),
    "byol": (["pretrain", "--method", "byol", "--synthetic", "1", "--out", "unused"],
             {"float": "lr", "bool": "progress", "none": "weights_path", "tuple": "crop_scale"}),
    "bench": (["bench", "--scale", "tiny", "--out", "unused"],
              {"none": "eval_step_limit", "int tuple": "train_seeds", "int": "train_steps"}),
}
# override text -> the value every command must end up with, per kind of field
TEXTS = {
    "float": [("3e-4", 3e-4), ("2", 2.0)],
    "int": [("7", 7), ("1e3", 1000)],
    "bool": [("false", False), ("True", True)],
    "none": [("none", None), ("null", None)],
    "tuple": [("(0.5,1)", [0.5, 1]), ("[0.5,1]", [0.5, 1]), ("0.5,1", [0.5, 1])],
    # (the bench validates each job's policy at once: a training seed must be an int)
    "int tuple": [("(3,1)", [3, 1]), ("[3,1]", [3, 1]), ("3,1", [3, 1])],
}
CASES = [(cmd, kind, text, want) for cmd, (_, keys) in COMMANDS.items() for kind in keys for text, want in TEXTS[kind]]


def printed_config(capsys, command: str, *sets: str) -> dict:
    argv, _ = COMMANDS[command]
    capsys.readouterr()
    assert main(argv + [f for s in sets for f in ("--set", s)] + ["--print-config"]) == 0
    return json.loads(capsys.readouterr().out)


def lookup(d: dict, key: str):
    for part in key.split("."):
        d = d[part]
    return d


@pytest.mark.parametrize("command, kind, text, want", CASES, ids=[f"{c}-{k}-{t}" for c, k, t, _ in CASES])
def test_the_same_text_gives_the_same_value_in_every_command(capsys, command, kind, text, want):
    key = COMMANDS[command][1][kind]
    got = lookup(printed_config(capsys, command, f"{key}={text}"), key)
    assert got == want and type(got) is type(want), f"{command}: --set {key}={text} gave {got!r}"


# The flags that stand for a key (train has them as pretrain does): (flag, text, key, value).
FLAGS = {
    "train": [("--steps", "7", "train.num_steps", 7), ("--batch-size", "5", "train.batch_size", 5),
              ("--device", "cpu", "train.device", "cpu")],
    "pretrain": [("--steps", "7", "optim.steps", 7), ("--batch-size", "5", "optim.batch_size", 5),
                 ("--device", "cpu", "run.device", "cpu")],
    "byol": [("--steps", "7", "steps", 7), ("--batch-size", "5", "batch_size", 5), ("--device", "cpu", "device", "cpu")],
}


@pytest.mark.parametrize("command", FLAGS)
def test_flags_set_their_keys_as_set_does(capsys, command):
    argv, _ = COMMANDS[command]
    flags = [word for flag, text, _, _ in FLAGS[command] for word in (flag, text)]
    capsys.readouterr()
    assert main(argv + flags + ["--print-config"]) == 0
    by_flags = json.loads(capsys.readouterr().out)
    assert [lookup(by_flags, key) for _, _, key, _ in FLAGS[command]] == [want for *_, want in FLAGS[command]]
    assert by_flags == printed_config(capsys, command, *(f"{key}={text}" for _, text, key, _ in FLAGS[command]))
    # a --set of the same key agreeing with the flag is fine; disagreeing, it is one line naming both
    flag, text, key, _ = FLAGS[command][0]
    assert main(argv + [flag, text, "--set", f"{key}={text}", "--print-config"]) == 0
    capsys.readouterr()
    assert main(argv + [flag, text, "--set", f"{key}=9", "--print-config"]) == 2
    assert capsys.readouterr().err.strip() == f"tacdex: error: {flag} {text} and --set {key}=9 disagree; give one of them"


@pytest.mark.parametrize("command", COMMANDS)
def test_unknown_key_is_one_line_naming_it_and_the_valid_ones(capsys, command):
    argv, keys = COMMANDS[command]
    real = next(iter(keys.values()))
    section, dot, name = real.rpartition(".")
    wrong = f"{section}{dot}no_such_key"
    capsys.readouterr()
    assert main(argv + ["--set", f"{wrong}=1", "--print-config"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"tacdex: error: unknown config key '{wrong}'; valid keys"), err
    assert real in err  # the valid keys of that section are listed


@pytest.mark.parametrize("command", COMMANDS)
def test_a_wrongly_typed_value_is_refused_naming_the_key(capsys, command):
    argv, keys = COMMANDS[command]
    key = keys.get("float") or keys["int"]
    assert main(argv + ["--set", f"{key}=fast", "--print-config"]) == 2
    assert f"tacdex: error: {key} is a" in capsys.readouterr().err


@pytest.mark.parametrize("cls", [PolicyConfig, PretrainConfig, BYOLConfig, BenchConfig])
def test_a_saved_config_loads_back_equal(cls):
    cfg = cls()
    assert from_dict(cls, json.loads(json.dumps(to_plain(cfg)))) == cfg


def test_values():
    assert [parse_value(t) for t in ("8", "1e3", "TRUE", "Null", "'a b'", "lf+nf", "[1, 2]")] == \
        [8, 1000.0, True, None, "a b", "lf+nf", [1, 2]]
    cfg = apply_overrides(PolicyConfig(), ["train.num_steps=1e3", "method=001", "vision.resize=48,48",
                                           "tactile.encoder_cfg.heads=8"])
    assert cfg.train.num_steps == 1000 and type(cfg.train.num_steps) is int
    assert cfg.method == "001" and cfg.vision.resize == (48, 48) and cfg.tactile.encoder_cfg == {"heads": 8}
    with pytest.raises(ValueError, match="train.num_steps is an int, got 1.5"):
        apply_overrides(PolicyConfig(), ["train.num_steps=1.5"])
    with pytest.raises(ValueError, match="train is a section; set one of its keys: train.batch_size, "):
        apply_overrides(PolicyConfig(), ["train=1"])
    with pytest.raises(ValueError, match="not of the form KEY=VALUE"):
        apply_overrides(PolicyConfig(), ["train.lr"])
    with pytest.raises(ValueError, match="unknown config key 'optm.lr'; valid keys: model.*, objective.*"):
        apply_overrides(PretrainConfig(), ["optm.lr=1"])


def test_train_preset_is_cpu_on_any_machine_and_paper_on_request(capsys, tmp_path, monkeypatch):
    import torch

    argv = ["train", "--data", "unused", "--method", "dp", "--out", "unused", "--print-config"]
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # a GPU does not change the default
    assert main(argv) == 0
    auto = json.loads(capsys.readouterr().out)
    monkeypatch.undo()
    assert main(argv + ["--preset", "paper"]) == 0
    paper = json.loads(capsys.readouterr().out)
    assert paper["diffusion"]["prediction_type"] == PolicyConfig().diffusion.prediction_type  # the published default
    assert main(argv + ["--preset", "cpu", "--set", "train.lr=1e-3"]) == 0
    cpu = json.loads(capsys.readouterr().out)
    assert cpu["diffusion"]["prediction_type"] == "sample" and cpu["vision"]["pool"] == "spatial_softmax"
    assert cpu["train"]["lr"] == 1e-3  # --set comes after the preset
    assert auto == {**cpu, "train": {**cpu["train"], "lr": auto["train"]["lr"]}}
    assert (auto["preset"], paper["preset"]) == ("cpu", "paper")  # each config says which it started from
    saved = tmp_path / "config.json"
    saved.write_text(json.dumps(cpu))
    assert main(argv + ["--config", str(saved), "--preset", "cpu"]) == 2
    assert "--preset and --config exclude each other" in capsys.readouterr().err


def test_cost_probe_says_once_what_the_rest_costs(capsys):
    from tacdex.runtime import CostProbe

    probe = CostProbe("train x", total_steps=100, start_step=0, after=2)
    for s in range(1, 6):
        probe.step(s)
    err = capsys.readouterr().err
    assert err.count("[cost] train x") == 1 and "the 98 steps left take about" in err
    quiet = CostProbe("train y", total_steps=100, start_step=0, enabled=False, after=2)
    quiet.step(3)
    assert "[cost]" not in capsys.readouterr().err


def test_runtime_cosine_schedule_has_diffusers_factors():
    """The policy's schedule moved from diffusers' get_scheduler to runtime.lr_schedule: the
    same factor at every step (warm-up, then cosine to 0)."""
    import torch
    from diffusers.optimization import get_cosine_schedule_with_warmup

    from tacdex.runtime import lr_schedule

    def factors(make):
        opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
        sched = make(opt)
        out = []
        for _ in range(120):
            out.append(sched.get_last_lr()[0])
            opt.step()
            sched.step()
        return out

    ours = factors(lambda o: lr_schedule(o, "cosine", 120, 7))
    theirs = factors(lambda o: get_cosine_schedule_with_warmup(o, 7, 120))
    assert ours == theirs


def test_a_patch_is_typed_pairs_checked_where_it_is_written():
    import copy
    import pickle

    from tacdex.policy.config import CPU_POLICY, PolicyPatch

    patch = PolicyPatch(("train.lr", 3e-4), "vision.widths=(16,32)", "method=001", ("tactile.encoder_cfg.heads", 8))
    assert patch == (("train.lr", 3e-4), ("vision.widths", (16, 32)), ("method", "001"), ("tactile.encoder_cfg.heads", 8))
    for copied in (PolicyPatch(*patch.texts()), pickle.loads(pickle.dumps(patch)), copy.deepcopy(patch), patch + ()):
        assert copied == patch and type(copied) is PolicyPatch
    assert PolicyPatch(*CPU_POLICY.texts()) == CPU_POLICY
    cfg = patch.apply(PolicyConfig())
    assert cfg.train.lr == 3e-4 and cfg.vision.widths == (16, 32) and cfg.method == "001"
    assert apply_overrides(PolicyConfig(), patch) == apply_overrides(PolicyConfig(), patch.texts()) == cfg
    with pytest.raises(ValueError, match="unknown config key 'tactile.net_force_fames'; valid keys in tactile:"):
        PolicyPatch(("tactile.net_force_fames", 8))
    with pytest.raises(ValueError, match="train.num_steps is an int, got 1.5"):
        PolicyPatch("train.num_steps=1.5")
    with pytest.raises(ValueError, match="a setting is KEY=VALUE text or a \\(key, value\\) pair, got 5"):
        PolicyPatch(5)


def test_the_string_choices_are_literal_types_that_agree_across_the_layers():
    """A Literal is written where each config declares its field; the lists a layer cannot
    import from another (torch keeps runtime out of the configs) must still agree."""
    from typing import get_args

    from tacdex import runtime
    from tacdex.policy import config as policy_config, methods
    from tacdex.pretrain import config as pretrain_config

    assert get_args(policy_config.LRSchedule) == get_args(pretrain_config.LRSchedule) == runtime.LR_SCHEDULES
    assert get_args(methods.NodeFeature) == get_args(pretrain_config.Feature)
    assert get_args(policy_config.PretrainingObjective) == get_args(pretrain_config.Objective) + ("byol",)
    assert set(get_args(policy_config.Preset)) == set(policy_config.PRESETS)
    # a choice reads as text, `none` included, and the config's validate names the choices
    assert apply_overrides(PolicyConfig(), ["vision.backbone=none", "tactile.feature_norm=layer"]).vision.backbone == "none"
    for item, message in [("vision.pool=max", "vision.pool must be 'avg' or 'spatial_softmax', got 'max'"),
                          ("diffusion.prediction_type=v_prediction", "diffusion.prediction_type must be one of epsilon, sample"),
                          ("tactile.window_input=3", "tactile.window_input must be one of mean, frame+mean, got '3'")]:
        with pytest.raises(ValueError, match=re.escape(message)):
            policy_config.apply_overrides(PolicyConfig(), [item])
    with pytest.raises(ValueError, match="a force pretraining names its node features"):
        methods.Pretraining("lf+nf")
