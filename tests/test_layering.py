"""The package reads top-down: each layer imports only the layers below it.

Read from the source (no imports run), so a violation names the module and the line.
The commands are layers like the others, at the top: `tacdex.cli` (the `tacdex` command
line, which finds each area's commands by name), then the areas' command modules (each
package's `cli`, `demo`, `log_cli`), then the teleop commands, which reuse the rig's. So
they may import the library, and no library module may import them.

A name of LAYERS is a unit: a top-level subpackage or module of `tacdex`, or a module inside
one (`policy.cli`); a module belongs to the longest name that is it or a package above it.
Inside one unit (its subpackages included) the modules may import each other, but not in a
circle. Imports inside functions count as well as those at module level: a function-level
import hides a circle from the interpreter, not from the reader, and none is needed (each
circle found so far was one module holding what belongs to the other).
"""
from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "tacdex"

#: bottom to top; each name a subpackage or module of `tacdex`, or a module inside one (`unit`)
LAYERS = [
    {"tacdex", "errors", "geometry", "extras"},  # the hand loader (tacdex_core's Hand), the error types, rotations, pip extras
    {"runstate"},  # atomic writes, run directories
    {"runtime", "config_overrides"},  # the training runtime, the one --set grammar
    {"tactile"},  # the hand contract's Python face: dimensions, layouts, force axes
    {"io"},  # logs
    {"data"},  # demonstrations: the replay buffer, log loading, LeRobot
    {"models", "sim", "view"},  # encoders, the simulator, the log viewer
    {"pretrain", "policy"},  # learning
    {"bench", "rig"},  # evaluation, the real rig
    {"experiments"},  # research probes and the closed-loop runner: they use the bench's evaluation
    {"cli"},  # the `tacdex` command line: its parser and error reporting
    {"demo", "log_cli", "bench.cli", "data.cli", "policy.cli", "pretrain.cli", "rig.cli", "sim.cli", "sim.tasks.cli",
     "view.cli"},  # the commands
    {"rig.teleop.cli"},  # the teleop commands (they share the rig's --workspace and --dry-run)
]


def module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = path.relative_to(package).with_suffix("").parts
    return ".".join(p for p in parts if p != "__init__") or "tacdex"


def unit(module: str, layers: list[set[str]] = LAYERS) -> str:
    """The name of `layers` that `module` belongs to: the longest that is it or a package above it."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if any(name in names for names in layers):
            return name
    raise AssertionError(f"tacdex.{module} is in no layer: add its package to LAYERS")


def layer_of(module: str, layers: list[set[str]] = LAYERS) -> int:
    name = unit(module, layers)
    return next(i for i, names in enumerate(layers) if name in names)


def imported_modules(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, module inside tacdex) for every import in the file, functions included."""
    is_package = path.name == "__init__.py"
    here = module.split(".") if module != "tacdex" else []
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names = [node.module or ""]
        elif isinstance(node, ast.ImportFrom):
            base = here if is_package else here[:-1]
            base = base[: len(base) - (node.level - 1)]
            if node.module:
                names = ["tacdex." + ".".join(base + [node.module])]
            else:  # `from . import x`: each name is a module (or an attribute of the package)
                names = ["tacdex." + ".".join(base + [a.name]) for a in node.names]
        for name in names:
            if name == "tacdex":
                found.append((node.lineno, "tacdex"))
            elif name.startswith("tacdex."):
                found.append((node.lineno, name[len("tacdex."):]))
    return found


@functools.cache
def package_modules(package: Path) -> frozenset[str]:
    return frozenset(module_name(p, package) for p in package.rglob("*.py"))


def resolved(target: str, modules: frozenset[str]) -> str:
    """`target` if it is one of `modules`, else the package that holds it (`from . import x`
    of an attribute of the package, `from . import __version__`)."""
    while target not in modules and target != "tacdex":
        target = target.rpartition(".")[0] or "tacdex"
    return target


def violations_of(path: Path, module: str, layers: list[set[str]] = LAYERS) -> list[str]:
    """The imports of one module that break the layering, one line each."""
    modules = package_modules(PACKAGE)
    found = []
    for line, target in imported_modules(path, module):
        target = resolved(target, modules)
        if unit(target, layers) == unit(module, layers):
            continue
        if layer_of(target, layers) >= layer_of(module, layers):
            found.append(f"{path.name}:{line}: tacdex.{module} (layer {layer_of(module, layers)}) "
                         f"imports tacdex.{target} (layer {layer_of(target, layers)})")
    return found


def test_every_module_imports_only_lower_layers():
    violations = []
    for path in sorted(PACKAGE.rglob("*.py")):
        violations += [f"{path.parent.relative_to(PACKAGE)}/{v}" for v in violations_of(path, module_name(path))]
    assert not violations, "layering broken:\n" + "\n".join(violations)


def package_graph(package: Path = PACKAGE, layers: list[set[str]] = LAYERS) -> dict[str, set[str]]:
    """module -> the modules of its own unit it imports (a name that is no module, e.g.
    `from . import x` of an attribute, stands for the package that holds it)."""
    paths = {module_name(p, package): p for p in sorted(package.rglob("*.py"))}
    names = frozenset(paths)
    return {m: {resolved(t, names) for _, t in imported_modules(p, m)
                if unit(resolved(t, names), layers) == unit(m, layers)} - {m}
            for m, p in paths.items()}


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The circles of `graph`: each strongly connected set of two or more modules, sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while not part or part[-1] != v:
                part.append(stack.pop())
            if len(part) > 1:
                circles.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(circles)


def test_no_import_circle_inside_a_package():
    circles = import_circles(package_graph())
    assert not circles, "import circles (module-level or inside functions):\n" + "\n".join(
        " <-> ".join(f"tacdex.{m}" for m in c) for c in circles)


def test_the_circle_check_sees_a_circle(tmp_path):
    pkg = tmp_path / "policy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .c import g\n")  # inside a function: still a circle
    (pkg / "c.py").write_text("from .a import x\nfrom ..sim import env\n")
    (pkg / "d.py").write_text("from .a import x\n")
    graph = package_graph(tmp_path)
    assert graph["policy.c"] == {"policy.a"}  # another package's module is not an edge here
    assert import_circles(graph) == [["policy.a", "policy.b", "policy.c"]]


def test_the_checker_sees_a_violation(tmp_path):
    # the checker itself must be able to fail: a simulator module importing the policy, the
    # bench and the command line; a policy module importing its own package's command; a
    # command importing another of its layer (while the commands below it are allowed)
    probe = tmp_path / "probe.py"
    probe.write_text("from ..policy import Policy\nfrom . import taxels\nimport tacdex.bench.rollout\n"
                     "from ..cli import main\n")
    names = [t for _, t in imported_modules(probe, "sim.probe")]
    assert names == ["policy", "sim.taxels", "bench.rollout", "cli"]
    found = violations_of(probe, "sim.probe")
    assert len(found) == 3 and "tacdex.policy" in found[0] and "tacdex.bench.rollout" in found[1]
    assert f"imports tacdex.cli (layer {len(LAYERS) - 3})" in found[2]
    own = tmp_path / "own.py"
    own.write_text("from .cli import train_parser_kw\nfrom .config import PolicyConfig\n")
    assert [unit(t) for _, t in imported_modules(own, "policy.own")] == ["policy.cli", "policy"]
    assert len(violations_of(own, "policy.own")) == 1 and "tacdex.policy.cli" in violations_of(own, "policy.own")[0]
    command = tmp_path / "cli.py"
    command.write_text("from tacdex.cli import run_reporting_errors\nfrom ..bench.cli import add_commands\n"
                       "from .methods import method_config\n")
    found = violations_of(command, "policy.cli")
    assert len(found) == 1 and "tacdex.bench.cli" in found[0]


def documented_layers(text: str) -> list[set[str]]:
    """The layer table of docs/architecture.md: the modules (in backticks) of each numbered
    row, bottom to top."""
    layers = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not cells[0].isdigit():
            continue
        assert int(cells[0]) == len(layers), f"docs/architecture.md: layer {cells[0]} is out of order"
        layers.append(set(re.findall(r"`([\w.]+)`", cells[1])))
    return layers


def test_the_architecture_page_lists_the_layers():
    # the page is the map a newcomer reads; LAYERS is what the checker enforces: they must agree
    doc = PACKAGE.parents[1] / "docs" / "architecture.md"
    assert documented_layers(doc.read_text()) == LAYERS, f"{doc}'s layer table differs from LAYERS in tests/test_layering.py"


def test_the_page_check_sees_a_difference():
    table = "| 0 | `tacdex`, `errors` | x |\n| 1 | `runstate` | x |\n| x | `cli` | not a layer |\n"
    assert documented_layers(table) == [{"tacdex", "errors"}, {"runstate"}]
    assert documented_layers(table.replace("`runstate`", "`runstate`, `io`")) != LAYERS[:2]
