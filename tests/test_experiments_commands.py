"""The commands that made results/ still name what exists and parse as written.

Every `python -m tacdex.experiments.NAME ...` in a code block of results/*/README.md and
docs/*.md is parsed by that module's own argparse parser, stopped before it runs (as the
README's flags-only commands are, `test_readme_commands.check_parses`): the shell variables
the block sets before it are expanded, and an optional `[--flag value|other]` is read with
its first alternative; a block after `<!-- no longer runs as written: why -->` (retired flags,
kept as the record of what was run) is passed over. A renamed module or a renamed or misspelt flag fails here. Every
`benches/NAME.py` and `tacdex.experiments.NAME` that these pages, the README or the package
name exists: `benches/` holds the speed benchmarks, `tacdex.experiments` the probes."""
from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

import pytest

from test_readme_commands import check_parses, run_module

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(ROOT.glob("results/*/README.md")) + sorted((ROOT / "docs").glob("*.md"))
BLOCK = re.compile(r"(?P<marker><!--[^>]*-->\s*\n)?```[a-z]*\n(?P<code>.*?)```", re.S)
RETIRED = re.compile(r"<!-- no longer runs as written: \S.*-->")  # a block of retired flags, kept as the record
ASSIGNMENT = re.compile(r"([A-Za-z_]\w*)=(\S.*)")
VARIABLE = re.compile(r'"\$(\w+)"|\$\{(\w+)\}|\$(\w+)')
OPTIONAL = re.compile(r"\[(--[^\]|]*)[^\]]*\]")  # [--seed 1|2] -> --seed 1
SHELL_OPERATORS = {";", "&&", "||", "|", ">", ">>", "2>", "&"}


def expand(text: str, variables: dict[str, str]) -> str:
    """$X, ${X} and "$X" as bash expands them, for the variables set (others are left as written)."""
    def value(m: re.Match) -> str:
        name = m[1] or m[2] or m[3]
        if name not in variables:
            return m[0]
        return shlex.quote(variables[name]) if m[1] else variables[name]

    return VARIABLE.sub(value, text)


def experiment_commands(text: str) -> list[tuple[str, list[str]]]:
    """(module, arguments) of each `python -m tacdex.experiments.X` command in the code blocks."""
    found = []
    for m in BLOCK.finditer(text):
        if m["marker"]:
            assert RETIRED.fullmatch(m["marker"].strip()), f"marker {m['marker'].strip()!r}, not <!-- no longer runs as written: why -->"
            continue
        block = m["code"]
        variables: dict[str, str] = {}
        for line in block.replace("\\\n", " ").splitlines():
            line = expand(line.strip(), variables)
            assigned = ASSIGNMENT.fullmatch(line)
            if assigned:
                words = shlex.split(assigned[2], comments=True)
                if len(words) == 1:
                    variables[assigned[1]] = words[0]
                continue
            words = shlex.split(OPTIONAL.sub(r"\1", line), comments=True)
            for i in range(1, len(words) - 1):
                if words[i] == "-m" and words[i - 1].endswith("python") and words[i + 1].startswith("tacdex.experiments."):
                    args = words[i + 2:]
                    end = next((k for k, w in enumerate(args) if w in SHELL_OPERATORS), len(args))
                    found.append((words[i + 1], args[:end]))
    return found


COMMANDS = [(f"{page.relative_to(ROOT)}: {module} {' '.join(args)[:60]}", module, args)
            for page in PAGES for module, args in experiment_commands(page.read_text())]


def test_the_pages_hold_experiment_commands():
    # the parser above must find what the results were made with (closed_loop made most of them)
    modules = {m for _, m, _ in COMMANDS}
    assert len(COMMANDS) > 50 and {"tacdex.experiments.closed_loop", "tacdex.experiments.touch_quantities"} <= modules


def test_variables_and_optional_words_are_read_as_bash_and_the_reader_would():
    block = ('```\nC="--task sort --episodes 50"\nL="--set=a=(\'load.z\',)"\nP=out/pre\n'
             'python -m tacdex.experiments.closed_loop $C "$L" --pretrained $P/best.pt --out x [--seed 1|2] \\\n'
             '    --steps 3   # a comment\npython benches/featurize.py\n```\n')
    assert experiment_commands(block) == [("tacdex.experiments.closed_loop", ["--task", "sort", "--episodes", "50", "--set=a=('load.z',)",
                                                                             "--pretrained", "out/pre/best.pt", "--out", "x", "--seed", "1",
                                                                             "--steps", "3"])]
    retired = "<!-- no longer runs as written: --x was retired -->\n```\npython -m tacdex.experiments.closed_loop --x 1\n```\n"
    assert experiment_commands(retired + block) == experiment_commands(block)


@pytest.mark.parametrize("module, args", [(m, a) for _, m, a in COMMANDS], ids=[w for w, _, _ in COMMANDS])
def test_the_experiment_commands_of_the_results_parse(module, args, monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)  # parsing must write nothing; if it did, not in the tree
    check_parses(monkeypatch, capsys, run_module(monkeypatch, module), module, args, f"{module} {' '.join(args)}")
    assert not list(tmp_path.iterdir())


def test_every_named_bench_and_experiment_exists():
    named = set()
    for path in PAGES + [ROOT / "README.md", ROOT / "Makefile", *sorted((ROOT / "python").rglob("*.py"))]:
        text = path.read_text()
        named |= {(path.name, f"benches/{m}") for m in re.findall(r"benches/(\w+\.(?:py|sh))\b", text)}
        named |= {(path.name, f"tacdex.experiments.{m}") for m in re.findall(r"tacdex\.experiments\.(\w+)", text)}
    assert any(n.startswith("benches/") for _, n in named) and any(n.startswith("tacdex.") for _, n in named)
    missing = sorted((where, n) for where, n in named
                     if not ((ROOT / n).is_file() if n.startswith("benches/") else importlib.util.find_spec(n)))
    assert not missing, f"named but absent (a probe is a module of tacdex.experiments, benches/ holds speed benchmarks): {missing}"
