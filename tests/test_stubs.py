"""The type stub of the compiled extension (python/tacdex_core/_native.pyi) declares every
public name of the module, every public method and attribute of its classes, and each
function with the parameters (names, kinds, defaults) the extension really takes."""
from __future__ import annotations

import ast
import inspect
from pathlib import Path

import pytest

import tacdex_core
from tacdex_core import _native

STUB = Path(tacdex_core.__file__).with_name("_native.pyi")
TREE = ast.parse(STUB.read_text())


def top_level() -> dict[str, ast.AST]:
    out = {}
    for node in TREE.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
        elif isinstance(node, ast.Assign):
            out.update({t.id: node for t in node.targets if isinstance(t, ast.Name)})
    return out


def members(cls: ast.ClassDef) -> dict[str, ast.FunctionDef]:
    return {n.name: n for n in cls.body if isinstance(n, ast.FunctionDef)}


def stub_parameters(fn: ast.FunctionDef) -> list[tuple[str, str, object]]:
    """(name, kind, default) of a stub function, `self` left out."""
    a = fn.args
    plain = a.posonlyargs + a.args
    defaults = [inspect.Parameter.empty] * (len(plain) - len(a.defaults)) + [ast.literal_eval(d) for d in a.defaults]
    out = [(p.arg, "positional", d) for p, d in zip(plain, defaults)]
    out += [(p.arg, "keyword", inspect.Parameter.empty if d is None else ast.literal_eval(d))
            for p, d in zip(a.kwonlyargs, a.kw_defaults)]
    return [p for p in out if p[0] != "self"]


def real_parameters(obj) -> list[tuple[str, str, object]] | None:
    try:
        sig = inspect.signature(obj)
    except (ValueError, TypeError):  # no __text_signature__ (pyo3 getters, some staticmethods)
        return None
    kinds = {inspect.Parameter.KEYWORD_ONLY: "keyword"}
    return [(p.name, kinds.get(p.kind, "positional"), p.default) for p in sig.parameters.values()
            if p.name not in ("self", "$self") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


PUBLIC = sorted(set(_native.__all__) | {n for n in dir(_native) if not n.startswith("_")})
CLASSES = [n for n in PUBLIC if isinstance(getattr(_native, n), type)]


def test_every_public_name_is_declared():
    missing = [n for n in PUBLIC if n not in top_level()]
    assert not missing, f"{STUB.name} lacks {missing}"
    assert ast.literal_eval(top_level()["__all__"].value) == list(_native.__all__)


@pytest.mark.parametrize("name", CLASSES)
def test_every_class_member_is_declared(name):
    cls = getattr(_native, name)
    declared = members(top_level()[name])
    missing = [m for m in vars(cls) if not m.startswith("_") and m not in declared]
    assert not missing, f"{STUB.name}: class {name} lacks {missing}"
    for m, fn in declared.items():
        if m.startswith("__") and m not in ("__init__", "__enter__", "__exit__"):
            continue
        target = cls if m == "__init__" else getattr(cls, m, None)
        assert target is not None, f"{STUB.name} declares {name}.{m}, which the extension does not have"
        if not any(isinstance(d, ast.Name) and d.id == "property" for d in fn.decorator_list):
            real = real_parameters(target)
            if real is not None:
                assert stub_parameters(fn) == real, f"{name}.{m}: stub {stub_parameters(fn)} != extension {real}"


@pytest.mark.parametrize("name", [n for n in PUBLIC if callable(getattr(_native, n)) and n not in CLASSES])
def test_function_signatures_match(name):
    real = real_parameters(getattr(_native, name))
    assert real is not None and stub_parameters(top_level()[name]) == real


def test_the_stub_ships_with_the_package():
    assert STUB.is_file() and (STUB.parent / "py.typed").is_file()
