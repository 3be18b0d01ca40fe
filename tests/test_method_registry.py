"""`tacdex.policy.methods.METHODS` is the one description of a method: the bench accepts what
it holds and refuses the rest by listing it, the report's rows and labels come from it, every
record's settings land in its configuration, and no other module keeps a table of methods."""
from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest

from tacdex.bench import make_config
from tacdex.bench.report import write_report
from tacdex.cli import main as cli
from tacdex.models import ENCODER_NAMES
from tacdex.policy import EVAL_ABLATIONS, METHODS, method_config, method_names
from tacdex.policy.methods import Method, trained_method

ROOT = Path(__file__).resolve().parents[1]
TRAINED = method_names(trained=True)
#: everything the bench's small scale validates against, for one task
SMALL = {"tasks": ("open_box",), "generalisation_tasks": (), "generalisation_methods": (), "eval_ablations": ()}


def test_the_bench_accepts_exactly_the_registrys_methods_baselines_and_ablations():
    assert set(make_config("small").methods) | set(make_config("small").baselines) <= set(METHODS)
    for name, m in METHODS.items():
        as_method = dict(SMALL, methods=(name,), baselines=())
        if m.trained:
            assert name in make_config("small", as_method).methods
        else:
            with pytest.raises(ValueError, match=f"unknown method {re.escape(repr(name))}"):
                make_config("small", as_method)
        as_baseline = dict(SMALL, methods=("dp",), baselines=(name,))
        if m.kind == "baseline":
            assert make_config("small", as_baseline).baselines == (name,)
        else:
            with pytest.raises(ValueError, match="unknown baseline"):
                make_config("small", as_baseline)
    assert EVAL_ABLATIONS == tuple(METHODS[n].ablation for n in method_names("evaluation")) == ("spatial", "force")
    assert make_config("small", {"eval_ablations": EVAL_ABLATIONS}).eval_ablations == EVAL_ABLATIONS


def _listed(message: str) -> set[str]:
    return {x.strip(" ()") for x in message.split("choose from ", 1)[1].split(",")}


def test_an_unknown_method_is_refused_with_the_known_ones(capsys, tmp_path):
    with pytest.raises(ValueError, match="unknown method 'nope'") as err:
        method_config("nope")
    assert set(TRAINED) <= _listed(str(err.value).split(" (evaluation-time")[0])
    # a row with no policy of its own is named as such, not as unknown
    for name in method_names(trained=False):
        with pytest.raises(ValueError, match=f"{re.escape(repr(name))} trains no policy of its own"):
            trained_method(name)
    with pytest.raises(ValueError, match="unknown method 'nope'") as err:
        make_config("small", dict(SMALL, methods=("ours", "nope")))
    assert _listed(str(err.value)) == set(TRAINED)
    with pytest.raises(ValueError, match="unknown baseline 'nope'") as err:
        make_config("small", dict(SMALL, baselines=("nope",)))
    assert _listed(str(err.value)) == set(method_names("baseline"))
    with pytest.raises(SystemExit):
        cli(["train", "--data", "x", "--method", "nope", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert "invalid choice: 'nope'" in err and all(n in err for n in TRAINED) and "replay" not in err.split("choose from")[1]


def _set_value(cfg, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def test_every_record_configures_its_policy():
    for name in TRAINED:
        m = METHODS[name]
        cfg = method_config(name)
        assert cfg.method == name and cfg.tactile.encoder == m.encoder and cfg.tactile.require_pretrained == m.require_pretrained
        assert cfg.tactile.pretraining_variant == (m.pretraining.objective if m.pretraining else None)
        for key, value in m.settings:
            assert not isinstance(value, str) or "=" not in value, f"{name}: {key} holds an override string"
            assert _set_value(cfg, key) == value, (name, key)
        assert m.encoder is None or m.encoder in ENCODER_NAMES
        assert m.step_s > 0
    for name in method_names("evaluation"):
        assert name == f"ours+{METHODS[name].ablation}"  # the bench's file and row names
    for name in method_names("withheld"):  # Table III trained without what its evaluation twin removes at evaluation
        cfg = method_config(name, ["tactile.require_pretrained=false"])
        assert cfg.tactile.freeze and f"ours+{cfg.tactile.ablation}" in method_names("evaluation")
    with pytest.raises(ValueError, match="kind must be one of"):
        Method("x", "table", "X", "x")
    with pytest.raises(ValueError, match="needs a tactile encoder"):
        Method("x", "policy", "X", "x", pretraining=METHODS["ours"].pretraining)


def _table_rows(md: str, heading: str) -> list[str]:
    section = md.split(heading, 1)[1].split("\n## ", 1)[0]
    return [line.split("|")[1].strip() for line in section.splitlines() if line.startswith("| ") and not line.startswith("| method")]


def test_every_row_of_the_report_is_labelled_by_its_record(tmp_path):
    ev = tmp_path / "eval"
    (ev / "generalisation").mkdir(parents=True)
    for name in METHODS:
        r = {"job": {"task": "flip", "label": name, "train_seed": 0}, "successes": 1, "n": 2, "causes": {"timeout": 1}}
        (ev / f"flip_{name}.json").write_text(json.dumps(r))
    cfg = make_config("tiny")
    summary = write_report(tmp_path, cfg, {"flip": {"success_rate": 0.5, "episodes": 2}}, {})
    md = (tmp_path / "results.md").read_text()
    by_label = {m.label: n for n, m in METHODS.items()}
    assert len(by_label) == len(METHODS)  # no two rows share a label
    tables = {"## Table I": ("policy", "baseline"), "## Table II": ("ablation",), "## Table III": ("evaluation", "withheld")}
    seen = set()
    for heading, kinds in tables.items():
        rows = [by_label[label] for label in _table_rows(md, heading)]  # a KeyError: a label from elsewhere
        expected = [n for n in METHODS if METHODS[n].kind in kinds]
        assert rows == expected if heading == "## Table I" else rows == ["ours", *expected]
        seen |= set(rows)
    assert seen == set(METHODS)
    assert {r["label"] for r in summary["table_I"]} == set(method_names("policy") + method_names("baseline"))
    assert "| 78% |" in md  # the paper's figure beside ours, from its record


def _method_names_in(node: ast.AST) -> set[str]:
    if isinstance(node, ast.Dict):
        items = node.keys
    elif isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        items = node.elts
    else:
        return set()
    return {i.value for i in items if isinstance(i, ast.Constant) and i.value in METHODS}


def test_no_other_module_keeps_a_table_of_methods():
    """A literal collection that names several methods (beyond the encoders of the same names)
    is a second table to keep in step; a scale's or a test's choice of two methods is not."""
    found = []
    for path in sorted((ROOT / "python" / "tacdex").rglob("*.py")) + sorted((ROOT / "benches").glob("*.py")):
        if path == ROOT / "python" / "tacdex" / "policy" / "methods.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = _method_names_in(node)
            if len(names) >= 3 and not names <= set(ENCODER_NAMES):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {sorted(names)}")
    assert not found, "method tables outside tacdex.policy.methods:\n" + "\n".join(found)
