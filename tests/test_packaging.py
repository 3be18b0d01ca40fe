"""pyproject.toml matches the code: the Python it needs, and extras that give every package
the code imports (and every package requirements.txt pins for `make test`)."""
from __future__ import annotations

import ast
import re
import sys
import tomllib
from pathlib import Path

from tacdex.extras import MODULE_EXTRA

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
FIRST_PARTY = {"tacdex", "tacdex_core"}
# import name -> distribution name, where they differ or the import is third-party
DISTRIBUTION = {"numpy": "numpy", **{module: dist for module, (dist, _) in MODULE_EXTRA.items()}}
BUILD_ONLY = {"maturin"}


def name_of(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement.strip(), maxsplit=1)[0].lower()


def closure(extra: str) -> set[str]:
    """The distributions `pip install tacdex[extra]` brings, following tacdex[...] references."""
    out: set[str] = {name_of(r) for r in PYPROJECT["dependencies"]}
    todo, seen = [extra], set()
    while todo:
        e = todo.pop()
        seen.add(e)
        for req in PYPROJECT["optional-dependencies"][e]:
            m = re.fullmatch(r"tacdex\[([\w,\-]+)\]", req.strip())
            if m:
                todo += [x for x in m[1].split(",") if x not in seen]
            else:
                out.add(name_of(req))
    return out


def imported_modules() -> dict[str, str]:
    """Top-level module -> a file of python/tacdex that imports it."""
    found = {}
    for path in sorted((ROOT / "python" / "tacdex").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for n in names:
                found.setdefault(n.split(".")[0], str(path.relative_to(ROOT)))
    return found


def test_requires_python_matches_the_code():
    assert PYPROJECT["requires-python"] == ">=3.11"  # tomllib (tacdex.io, the tests) is 3.11+
    assert sys.version_info >= (3, 11)


def test_the_extensions_stable_abi_is_requires_python():
    # abi3-pyXY is the oldest Python the extension's wheel says it loads on: older than
    # requires-python, pip would offer the wheel to Pythons the package refuses
    pyo3 = tomllib.loads((ROOT / "crates" / "tacdex_py" / "Cargo.toml").read_text())["dependencies"]["pyo3"]
    abi3 = [f for f in pyo3["features"] if f.startswith("abi3-py")]
    minimum = re.fullmatch(r">=(\d+)\.(\d+)", PYPROJECT["requires-python"])
    assert abi3 == [f"abi3-py{minimum[1]}{minimum[2]}"], (abi3, PYPROJECT["requires-python"])


def test_every_import_comes_with_an_extra():
    third_party = {m: f for m, f in imported_modules().items()
                   if m not in sys.stdlib_module_names and m not in FIRST_PARTY}
    unknown = {m: f for m, f in third_party.items() if m not in DISTRIBUTION}
    assert not unknown, f"imports with no distribution named in this test (add it, and to an extra): {unknown}"
    missing = {m: f for m, f in third_party.items() if DISTRIBUTION[m] not in closure("all")}
    assert not missing, f"tacdex[all] does not install what these import: {missing}"


def test_requirements_are_the_extras():
    pinned = {name_of(line) for line in (ROOT / "requirements.txt").read_text().splitlines()
              if line.strip() and not line.startswith("#")}
    assert pinned - BUILD_ONLY - closure("test") == set(), "requirements.txt pins what no extra installs"
    assert closure("all") - pinned - {"pillow"} == set(), "an extra installs what `make test` does not pin"


def test_each_extra_is_self_contained():
    # every extra resolves (no reference to an extra that does not exist)
    for extra in PYPROJECT["optional-dependencies"]:
        assert closure(extra)


def test_every_optional_module_names_an_extra_that_installs_it():
    for module, (dist, extra) in MODULE_EXTRA.items():
        assert extra in PYPROJECT["optional-dependencies"], (module, extra)
        assert dist in closure(extra), f"{module}: tacdex[{extra}] does not install {dist}"
    third_party = set(imported_modules()) - FIRST_PARTY - set(sys.stdlib_module_names) - {"numpy"}
    assert not third_party - set(MODULE_EXTRA), f"imports without an extra in tacdex.extras: {third_party - set(MODULE_EXTRA)}"


def test_a_missing_extra_ends_in_one_line_and_a_bug_keeps_its_traceback(capsys):
    import pytest

    from tacdex.cli import run_reporting_errors

    def needs(name):
        def func(args):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return func

    assert run_reporting_errors(needs("mujoco"), None) == 2
    err = capsys.readouterr().err.strip()
    assert err == 'tacdex: error: this command needs mujoco, which is not installed: pip install "tacdex[sim]" (or "tacdex[all]")'
    with pytest.raises(ModuleNotFoundError):
        run_reporting_errors(needs("tacdex.no_such_module"), None)


def test_an_extra_that_cannot_install_on_a_python_carries_its_marker():
    # dex-retargeting wants Python < 3.13: without a marker, `pip install "tacdex[all]"` cannot
    # resolve on 3.13 at all; with it, [all] installs there without teleop's retargeting, and
    # `tacdex teleop` names what is missing and why.
    from packaging.requirements import Requirement

    from tacdex.extras import PYTHON_BELOW, missing_extra_message

    below = {}
    for extra, reqs in PYPROJECT["optional-dependencies"].items():
        for text in reqs:
            req = Requirement(text)
            if req.name == "tacdex" or req.marker is None:
                continue
            for env in ({"python_version": "3.11"}, {"python_version": "3.12"}):
                assert req.marker.evaluate(env), f"[{extra}] {text}: left out on a Python that requires-python allows"
            if not req.marker.evaluate({"python_version": "3.13"}):
                below.setdefault(req.name, (3, 13))
    assert "dex-retargeting" in below, "dex-retargeting (Python < 3.13) has no marker in [teleop]"
    # a marker on a distribution that another requirement installs everywhere (teleop's numpy
    # 2.2 floor; numpy itself is a base dependency) leaves nothing out
    unconditional = {name_of(r) for r in PYPROJECT["dependencies"]} | {
        Requirement(t).name for reqs in PYPROJECT["optional-dependencies"].values() for t in reqs
        if Requirement(t).marker is None}
    assert {d: v for d, v in below.items() if d not in unconditional} == PYTHON_BELOW
    err = ModuleNotFoundError("No module named 'dex_retargeting'", name="dex_retargeting")
    line = missing_extra_message(err, python=(3, 13))
    assert "dex-retargeting" in line and "Python < 3.13" in line and "\n" not in line, line
    assert missing_extra_message(err, python=(3, 12)) == (
        'this command needs dex-retargeting, which is not installed: pip install "tacdex[teleop]" (or "tacdex[all]")')


def test_the_metadata_says_what_the_files_hold():
    """The licence the metadata names is the LICENSE file's, its classifier says the same, the
    readme exists, and the Python classifiers start at requires-python (issue 35, item 3)."""
    license_text = (ROOT / "LICENSE").read_text()
    assert PYPROJECT["license"]["text"] == "MIT" and license_text.startswith("MIT License")
    assert "License :: OSI Approved :: MIT License" in PYPROJECT["classifiers"]
    assert (ROOT / PYPROJECT["readme"]).is_file()
    floor = tuple(int(x) for x in re.fullmatch(r">=(\d+)\.(\d+)", PYPROJECT["requires-python"]).groups())
    versions = sorted(tuple(int(x) for x in c.rsplit(" ", 1)[1].split(".")) for c in PYPROJECT["classifiers"]
                      if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c))
    assert versions and versions[0] == floor, f"the classifiers' Pythons {versions} do not start at requires-python {floor}"


def test_the_metadata_links_to_the_project():
    """PyPI's sidebar shows [project.urls]: each link a user looks for is there, on one
    repository, and the documentation link names a folder the source tree has (issue 35,
    item 3)."""
    urls = PYPROJECT.get("urls", {})
    assert {"Homepage", "Repository", "Documentation", "Issues"} <= set(urls), sorted(urls)
    repo = urls["Repository"]
    assert re.fullmatch(r"https://github\.com/[\w.-]+/[\w.-]+", repo), repo
    assert urls["Homepage"] == repo and urls["Issues"] == f"{repo}/issues"
    docs = re.fullmatch(re.escape(repo) + r"/tree/main/(.+)", urls["Documentation"])
    assert docs and (ROOT / docs[1]).is_dir(), urls["Documentation"]
