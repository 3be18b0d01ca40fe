"""`tacdex bench` end to end at the tiny scale: every stage runs, the tables and pictures are
written, a second run resumes without redoing anything, and bad settings are refused."""
from __future__ import annotations

import dataclasses
import json
import re

import pytest

from tacdex.bench import Bench, make_config
from tacdex.bench.report import export_results
from tacdex.cli import main as cli


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "run"
    cfg = make_config("tiny")
    summary = Bench(cfg, out, progress=False, log=lambda s: None).run()
    return cfg, out, summary


def test_every_stage_leaves_its_outputs(tiny_run):
    cfg, out, summary = tiny_run
    assert (out / "pretrain" / "canonical-lf+nf" / "best.pt").exists()
    assert (out / "demos" / "flip.zarr").exists()
    for m in cfg.methods:
        assert (out / "policies" / "flip" / m / "policy" / "model.safetensors").exists()
    # the tactile methods get `tactile_overrides`, the others not
    frames = {m: json.loads((out / "policies" / "flip" / m / "config.json").read_text())["tactile"]["net_force_frames"]
              for m in ("ours", "dp", "privileged")}
    assert frames == {"ours": 2, "dp": 0, "privileged": 0}
    for name in ("results.md", "results.json", "table_I.png", "table_II.png", "table_III.png", "bench_config.json", "timings.json"):
        assert (out / name).stat().st_size > 0, name
    md = (out / "results.md").read_text()
    assert "## Table I" in md and "## Table III" in md and "78%" in md  # the paper's figure beside ours


def test_tables_count_every_episode(tiny_run):
    cfg, out, summary = tiny_run
    rows = {r["label"]: r for r in summary["table_I"]}
    assert set(rows) == {"ours", "dp", "replay", "dp-proprio", "privileged"}
    for label, r in rows.items():
        seeds = len(cfg.seeds_of(label)) if label != "replay" else 1
        n = seeds * cfg.eval_episodes  # every training seed on the same held-out episodes
        assert r["n"] == n and 0 <= r["successes"] <= r["n"]
        t = r["per_task"]["flip"]
        assert sum(t["causes"].values()) == n and len(t["per_seed"]) == seeds
        lo, hi = t["ci95"]
        assert 0 <= lo <= r["successes"] / n <= hi <= 1
        assert (t["p_vs_ours"] is None) == (label == "ours")
    assert len(cfg.seeds_of("ours")) == 2 and len(cfg.seeds_of("hato")) == 1
    assert (out / "policies" / "flip" / "ours-s1" / "policy" / "model.safetensors").exists()
    labels = [r["label"] for r in summary["table_III"]]
    assert labels == ["ours", "ours+spatial", "ours+force"]
    gen = summary["generalisation"]
    assert gen and set(gen[0]["variants"]) == {"green_cap", "heavy_cap", "slippery_cap", "light_cap"}
    for v in gen[0]["variants"].values():
        assert v["n"] == cfg.generalisation_episodes
    # held-out seeds: disjoint from the demonstrations'
    demo_seeds = set(json.loads((out / "demos" / "flip" / "bench_done.json").read_text())["seeds"])
    ev = json.loads((out / "eval" / "flip_ours.json").read_text())
    assert demo_seeds.isdisjoint(e["seed"] for e in ev["episodes"])
    assert all(e["steps"] <= cfg.eval_step_limit for e in ev["episodes"])


def test_rollout_gif_has_the_episode(tiny_run):
    from PIL import Image

    cfg, out, _ = tiny_run
    ev = json.loads((out / "eval" / "flip_ours.json").read_text())
    gif = Image.open(out / "gifs" / "flip_ours.gif")
    assert gif.n_frames == ev["episodes"][0]["steps"] + 1  # the first observation, then one per step
    # the camera (96 x 96), a gap of 4, the tactile image scaled to the camera's height; a caption strip; all 2x
    assert gif.size == (2 * (96 + 4 + 96), 2 * (96 + 12))


def test_rerun_resumes_without_redoing(tiny_run):
    cfg, out, _ = tiny_run
    before = {p: p.stat().st_mtime_ns for p in out.rglob("model.safetensors")}
    logs = []
    Bench(cfg, out, progress=False, log=logs.append).run()
    assert all("skipped" in line or "done in" in line for line in logs), logs
    assert before and {p: p.stat().st_mtime_ns for p in out.rglob("model.safetensors")} == before


def test_other_settings_in_the_same_directory_are_refused(tiny_run):
    cfg, out, _ = tiny_run
    other = make_config("tiny", {"train_steps": 4})
    with pytest.raises(ValueError, match="train_steps"):
        Bench(other, out, progress=False, log=lambda s: None).run()


def test_export_copies_the_report_not_the_checkpoints(tiny_run, tmp_path):
    _, out, _ = tiny_run
    dest = export_results(out, tmp_path / "results")
    names = {p.relative_to(dest).as_posix() for p in dest.rglob("*") if p.is_file()}
    assert "results.md" in names and "table_I.png" in names and "gifs/flip_ours.gif" in names
    assert "curves/policy_flip_ours.png" in names
    assert not any(n.endswith((".pt", ".safetensors", ".mcap")) for n in names)


@pytest.mark.parametrize("args, message", [
    (["--methods", "ours,nope"], "unknown method 'nope'"),
    (["--tasks", "juggle"], "unknown task 'juggle'"),
    (["--set", "train_steps"], "not of the form KEY=VALUE"),
    (["--set", "trian_steps=3"], "unknown config key 'trian_steps'; valid keys: scale, tasks,"),
    (["--methods", "dp", "--ablations", "spatial"], "evaluation-time ablations apply to `ours`"),
    (["--seeds", "5:5"], "must be 'A:B' with B > A"),
    (["--set", "eval_seed=3"], "may overlap the demonstration seeds"),
    (["--set", "demos_by_task={'juggle': 3}"], "demos_by_task: 'juggle'"),
    # a policy setting inside a tuple is read before any stage runs, not when its job starts
    (["--set", "tactile_overrides=('tactile.net_force_fames=8',)"],
     "tactile_overrides: unknown config key 'tactile.net_force_fames'; valid keys in tactile:"),
    (["--set", "task_overrides={'flip': ('clok_steps=-1',)}"], "task_overrides['flip']: unknown config key 'clok_steps'"),
    (["--methods", "dp", "--ablations", "", "--set", "generalisation_methods=()", "--set", "tactile_overrides=('tactile.net_force_fames=8',)"],
     "unknown config key 'tactile.net_force_fames'"),  # even where no method reads it
    (["--set", "tactile_overrides=('tactile.net_force_frames=-1',)"],
     "the policy settings of flip/ours: tactile.net_force_frames must be >= 0"),  # each job's whole config is validated
])
def test_bad_settings_name_the_problem(tmp_path, capsys, args, message):
    assert cli(["bench", "--scale", "tiny", "--out", str(tmp_path / "x")] + args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_make_config_refuses_a_misspelt_key_in_a_scale_a_preset_or_an_override(monkeypatch):
    # make_config runs no stage: what it refuses is refused before any (the CLI's cases above
    # check that no output directory is made)
    from tacdex.bench import config
    from tacdex.policy.config import PRESETS, PolicyPatch

    for scale in config.SCALES:  # every shipped scale's policy settings read as PolicyConfig keys
        make_config(scale)
    monkeypatch.setitem(config.SCALES, "small", dataclasses.replace(config.SCALES["small"], task_overrides={"sort": ("clok_steps=-1",)}))
    with pytest.raises(ValueError, match=r"task_overrides\['sort'\]: unknown config key 'clok_steps'"):
        make_config("small")
    # a preset is a typed patch (a scale's policy_overrides is one: CPU_POLICY), refused where it is written
    with pytest.raises(ValueError, match="unknown config key 'vision.widhts'; valid keys in vision:"):
        PolicyPatch(*PRESETS["cpu"], ("vision.widhts", (16, 32)))
    # overrides, as fields or as --set texts, anywhere in the settings, an input's name included
    for overrides, sets, message in [
        ({"policy_overrides": ("vision.widhts=(8,16)",)}, [], "policy_overrides: unknown config key 'vision.widhts'"),
        ({}, ["policy_overrides=('vision.widhts=(8,16)',)"], "policy_overrides: unknown config key 'vision.widhts'"),
        ({}, ["tactile_overrides=('tactile.net_force_fames=8',)"], "tactile_overrides: unknown config key 'tactile.net_force_fames'"),
        ({}, ["task_overrides={'flip': ('clok_steps=-1',)}"], "task_overrides['flip']: unknown config key 'clok_steps'"),
        ({}, ["tactile_overrides=('inputs=image,tactile,proprio,net_force,wrist_lfit',)"],
         "the policy settings of flip/ours: inputs: no observation input is named 'wrist_lfit'"),
        ({"trian_steps": 3}, [], "unknown config key 'trian_steps'"),
    ]:
        with pytest.raises(ValueError, match=re.escape(message)):
            make_config("tiny", overrides, sets)


def test_a_scales_settings_for_a_task_the_run_does_not_have_are_kept_and_a_misspelt_task_is_refused():
    # the small scale carries sort's clock; a run of open_box alone (results/small-open_box) must still start
    cfg = make_config("small", sets=["tasks=('open_box',)", "generalisation_tasks=()"])
    assert cfg.tasks == ("open_box",) or list(cfg.tasks) == ["open_box"]
    for key in ("task_overrides={'sortt': ('clock_steps=-1',)}", "demos_by_task={'sortt': 3}"):
        with pytest.raises(ValueError, match="'sortt'.*needs a task name"):
            make_config("small", sets=[key])


def test_print_config_resolves_overrides(capsys):
    assert cli(["bench", "--scale", "small", "--out", "unused", "--tasks", "sort", "--set", "train_steps=7", "--print-config"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["tasks"] == ["sort"] and cfg["train_steps"] == 7 and cfg["generalisation_tasks"] == ["sort"]


def test_tasks_use_their_own_demo_noise_and_count():
    from tacdex.bench.config import make_config
    from tacdex.sim.tasks import task_class

    cfg = make_config("small", sets=["demos_by_task={'sort': 700}"])
    assert cfg.demos_of("sort") == 700 and cfg.demos_of("open_box") == cfg.demos
    assert cfg.demo_noise_of("sort") == task_class("sort").demo_noise  # its sideways window
    assert cfg.demo_noise_of("open_box").wrist_m == cfg.demo_noise_m  # no window of its own
    plain = make_config("small", sets=["task_demo_noise=false"])
    assert plain.demo_noise_of("sort").wrist_m == plain.demo_noise_m


def test_a_second_run_adds_its_cells_to_the_same_tables(tiny_run):
    cfg, out, _ = tiny_run
    more = make_config("tiny", {"tasks": ("open_box",), "methods": ("hato",), "eval_ablations": (), "generalisation_methods": (),
                                "generalisation_tasks": ()})
    summary = Bench(more, out, progress=False, log=lambda s: None).run()
    rows = {r["label"]: r for r in summary["table_I"]}
    assert summary["tasks"] == ["flip", "open_box"]
    assert rows["hato"]["per_task"]["flip"] is None and rows["hato"]["per_task"]["open_box"]["n"] == cfg.eval_episodes
    assert rows["ours"]["per_task"]["open_box"] is None and rows["ours"]["per_task"]["flip"] is not None  # the first run's rows stay
    assert rows["privileged"]["per_task"]["open_box"] is not None  # the baseline rows on the added task
    assert [r["label"] for r in summary["table_III"]] == ["ours", "ours+spatial", "ours+force"]
    record = json.loads((out / "bench_config.json").read_text())
    assert record["methods"] == ["ours", "dp", "hato"] and record["tasks"] == ["flip", "open_box"]
    assert set(json.loads((out / "eval" / "experts.json").read_text())) == {"flip", "open_box"}
    with pytest.raises(ValueError, match="train_seeds"):
        Bench(make_config("tiny", {"train_seeds": (5,)}), out, progress=False, log=lambda s: None).run()


def test_pretraining_on_the_demonstrations_is_one_per_task_after_its_demos(tmp_path):
    """pretrain_data='demos': no play data; each task's pretraining reads that task's
    demonstrations, runs after them, and its policies load it."""
    cfg = make_config("tiny", {"methods": ("ours",), "baselines": (), "eval_ablations": (), "generalisation_tasks": (),
                               "generalisation_methods": (), "pretrain_data": "demos", "workers": 1})
    bench = Bench(cfg, tmp_path / "run", progress=False, log=lambda s: None)
    deps = {j.name: j.deps for j in bench.plan()}
    assert "play data" not in deps and deps["pretrain flip/canonical-lf+nf"] == ("demos flip",)
    assert "pretrain flip/canonical-lf+nf" in deps["train flip/ours"]
    bench.run(stop_after="pretrain")
    assert (tmp_path / "run" / "pretrain" / "flip" / "canonical-lf+nf" / "best.pt").exists()
    assert not (tmp_path / "run" / "play").exists()
    with pytest.raises(ValueError, match="pretrain_data must be one of"):
        make_config("tiny", {"pretrain_data": "demo"})


def _bench_commands() -> list[tuple[str, list[str]]]:
    """(where, arguments) of every `tacdex bench` command in a code block of the results/
    READMEs and docs/bench.md (a `\\` continues a command on the next line)."""
    import re
    import shlex
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    found = []
    for path in sorted(root.glob("results/*/README.md")) + [root / "docs" / "bench.md"]:
        for block in re.findall(r"```[a-z]*\n(.*?)```", path.read_text(), re.S):
            for line in block.replace("\\\n", " ").splitlines():
                if line.strip().startswith("tacdex bench"):
                    found.append((f"{path.relative_to(root)}: {line.strip()[:80]}", shlex.split(line, comments=True)[2:]))
    return found


BENCH_COMMANDS = _bench_commands()


@pytest.mark.parametrize("args", [a for _, a in BENCH_COMMANDS], ids=[w for w, _ in BENCH_COMMANDS])
def test_the_bench_commands_of_the_results_still_resolve(args, capsys):
    """Each recorded command's flags and `--set`s (policy settings in tuples of KEY=VALUE texts
    among them) read through make_config as they did when the run was made."""
    assert cli(["bench", *args, "--print-config"]) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["scale"]


def test_a_run_recorded_with_patches_spelt_otherwise_resumes(tmp_path):
    """A patch is compared by its typed pairs: bench_config.json of an earlier version spelt
    the CPU preset's values as written in code then ("vision.widths=(16,32,64)")."""
    cfg = make_config("small")
    recorded = cfg.to_dict()
    recorded["policy_overrides"] = ["vision.widths=(16,32,64)", "vision.pool=spatial_softmax", "train.lr=3e-4", "train.lr_warmup_steps=50",
                                    "train.checkpoint_every=500", "diffusion.prediction_type=sample"]
    recorded["tactile_overrides"] = ["tactile.freeze=true", "tactile.feature_norm=whiten", "tactile.window=8", "tactile.window_input=frame+mean"]
    (tmp_path / "bench_config.json").write_text(json.dumps(recorded))
    Bench(cfg, tmp_path, progress=False, log=lambda s: None)._check_config()
    recorded["tactile_overrides"] = ["tactile.freeze=false"]
    (tmp_path / "bench_config.json").write_text(json.dumps(recorded))
    with pytest.raises(ValueError, match=r"other settings \(tactile_overrides\)"):
        Bench(cfg, tmp_path, progress=False, log=lambda s: None)._check_config()
