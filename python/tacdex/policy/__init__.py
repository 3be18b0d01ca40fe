"""tacdex.policy: the visuo-tactile diffusion policy (training, inference, the methods).

    from tacdex.policy import Policy, method_config, train

The names below are imported from their modules on first use, so that `import
tacdex.policy.cli` (what `tacdex --help` does) does not import torch. A module that fails
to import raises on first use of any of its names, as an eager import would.
"""
from __future__ import annotations

import importlib
import sys
import types

# exported name -> the module of this package that defines it
_EXPORTS = {
    "PolicyConfig": "config", "apply_overrides": "config",
    "METHODS": "methods", "Method": "methods", "build_model": "methods", "method_config": "methods", "method_names": "methods",
    "EVAL_ABLATIONS": "methods",
    "Policy": "policy",
    "train": "train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


class _Package(types.ModuleType):
    """`tacdex.policy.train` is the function, as it was when this package imported it
    eagerly: importing the submodule `tacdex.policy.train` (which binds the package's
    attribute of that name to the module) leaves the function in place."""

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, types.ModuleType) and name in _EXPORTS and _EXPORTS[name] == name:
            return  # the submodule stays reachable as sys.modules["tacdex.policy.train"]
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
