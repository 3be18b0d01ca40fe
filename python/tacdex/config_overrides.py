"""The one config grammar of every command (`tacdex pretrain`, `tacdex pretrain --method byol`,
`tacdex train`, `tacdex bench`).

A config is a dataclass, possibly holding other dataclasses (its sections). An override is
``--set KEY=VALUE``, KEY the dotted path of a field as `--print-config` shows it
(``optim.lr``, ``unet.down_dims``, ``train_steps``). VALUE is read by `parse_value` and then
converted to the field's declared type by `coerce`, so one string gives one typed value in
every command:

* ``3e-4`` -> 0.0003, ``8`` -> 8 (an int field also takes ``1e3``; a float field takes ``8``);
* ``true``/``false``, ``none``/``null`` (any case) -> True/False, None;
* Python literals: ``[256,512,1024]``, ``(80,80)``, ``'quoted text'``, ``{"k": 1}``;
* anything else stays text: ``lf+nf``, ``spatial_softmax``;
* a tuple field takes a list, a tuple, or comma-separated text (``open_box,sort``);
* a text field keeps the text as written (``--set run.name=001`` is "001", not 1).

Saved configs (``config.json``) load through the same conversion (`from_dict`), so a value
has the same type whether it came from the command line or from a file.

A config class may list the keys it no longer has in ``RETIRED`` (key -> `Retired`): a saved
config or an override that holds one at the value that stayed is accepted without it, any
other value is refused by a `RetiredOptionError` naming the key, the value and the
``results/`` README that says why the option went.
"""
from __future__ import annotations

import ast
import copy
import dataclasses
import functools
import types
import typing
from typing import Any, Iterable, Mapping, NamedTuple, TypeVar

from .errors import InputError

C = TypeVar("C")
_NONE = ("none", "null")
_BOOL = {"true": True, "false": False}


def parse_value(text: str) -> Any:
    """The value of one override's text, before the field's type is applied."""
    low = text.strip().lower()
    if low in _NONE:
        return None
    if low in _BOOL:
        return _BOOL[low]
    try:
        return ast.literal_eval(text.strip())
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return text


class Retired(NamedTuple):
    """A key that earlier configs had: `default` is its value whose behaviour stayed, `record`
    the results/ README that says why it went."""
    default: Any
    record: str


class RetiredOptionError(InputError):
    """A saved config or an override sets a retired option to other than its default."""


def drop_retired(cfg_cls, key: str, value: Any) -> bool:
    """True where `key` is one of `cfg_cls.RETIRED` held at its default (the caller drops it);
    a RetiredOptionError where it holds another value; False for any other key."""
    retired = getattr(cfg_cls, "RETIRED", {}).get(key)
    if retired is None:
        return False
    if value == retired.default:
        return True
    raise RetiredOptionError(f"{key}={value!r}: this option was retired in session 20 (see {retired.record}); "
                             f"a config may hold it only at its default, {retired.default!r}")


def split_override(item: str) -> tuple[str, str]:
    key, eq, raw = item.partition("=")
    if not eq or not key.strip():
        raise ValueError(f"--set {item!r} is not of the form KEY=VALUE (e.g. --set optim.lr=3e-4)")
    return key.strip(), raw


@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _optional_of(hint) -> tuple[bool, Any]:
    """(None allowed, the type without None) of an annotation."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return len(args) < len(typing.get_args(hint)), (args[0] if len(args) == 1 else Any)
    return False, hint


def _deep_tuple(v):
    return tuple(_deep_tuple(x) for x in v) if isinstance(v, (list, tuple)) else v


def coerce(hint, value: Any, key: str, text: str | None = None) -> Any:
    """`value` as the type `hint` declares, or ValueError naming `key`. `text` is the override
    as written, which a text field keeps."""
    nullable, base = _optional_of(hint)
    origin = typing.get_origin(base) or base
    if value is None:
        if nullable or base is Any:
            return None
        if origin is str and text is not None:
            return text.strip()
        raise ValueError(f"{key} cannot be none (it is a {getattr(origin, '__name__', origin)})")
    if origin is bool:
        if isinstance(value, bool):
            return value
    elif origin is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif origin is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif origin is str:
        if isinstance(value, str):
            return value
        if text is not None:
            return text.strip()
    elif origin is tuple:
        if isinstance(value, (list, tuple)):
            return _deep_tuple(value)
        if isinstance(value, str):
            return tuple(x.strip() for x in value.split(",") if x.strip())
        return (value,)
    elif origin is list:
        if isinstance(value, (list, tuple)):
            return list(value)
    elif origin is dict:
        if isinstance(value, Mapping):
            return dict(value)
    else:
        return value
    name = getattr(origin, "__name__", str(origin))
    raise ValueError(f"{key} is a{'n' if name[0] in 'aeiou' else ''} {name}{' or none' if nullable else ''}, "
                     f"got {text.strip() if text is not None else repr(value)}")


def keys_of(cfg, prefix: str = "") -> list[str]:
    """Every settable key of `cfg`, dotted, in field order."""
    out = []
    for f in dataclasses.fields(cfg):
        sub = getattr(cfg, f.name)
        if dataclasses.is_dataclass(sub):
            out += keys_of(sub, f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def _unknown(key: str, node, prefix: str) -> ValueError:
    names = [f"{prefix}{f.name}" + (".*" if dataclasses.is_dataclass(getattr(node, f.name)) else "")
             for f in dataclasses.fields(node)]
    where = f" in {prefix[:-1]}" if prefix else ""
    return ValueError(f"unknown config key {key!r}; valid keys{where}: {', '.join(names)}")


def set_key(cfg, key: str, value: Any, text: str | None = None) -> None:
    """Set the field at dotted `key` of `cfg` (in place) to `value` as its declared type. A key
    that goes on past a dict field sets an entry of that dict (encoder options)."""
    if drop_retired(type(cfg), key, value):
        return
    parts = key.split(".")
    node, prefix = cfg, ""
    for i, name in enumerate(parts):
        if isinstance(node, dict):
            for p in parts[i:-1]:
                node = node.setdefault(p, {})
            node[parts[-1]] = value
            return
        if name not in {f.name for f in dataclasses.fields(node)}:
            raise _unknown(key, node, prefix)
        last = i == len(parts) - 1
        cur = getattr(node, name)
        if dataclasses.is_dataclass(cur):
            if last:
                raise ValueError(f"{key} is a section; set one of its keys: {', '.join(keys_of(cur, key + '.'))}")
        elif last:
            setattr(node, name, coerce(_hints(type(node))[name], value, key, text))
            return
        elif not isinstance(cur, dict):
            raise _unknown(key, node, prefix)
        node, prefix = cur, f"{prefix}{name}."


def apply_overrides(cfg: C, items: Iterable[str], root: str | None = None) -> C:
    """A copy of `cfg` with the ``KEY=VALUE`` overrides `items` applied in order. With `root`,
    keys are written ``root.KEY`` (the BYOL options are ``byol.steps``, ...)."""
    new = copy.deepcopy(cfg)
    for item in items:
        key, text = split_override(item)
        path = key
        if root is not None:
            head, dot, path = key.partition(".")
            if head != root or not dot:
                raise ValueError(f"unknown config key {key!r}; valid keys: {', '.join(f'{root}.{k}' for k in keys_of(cfg))}")
        set_key(new, path, parse_value(text), text)
    return new


# -- flags that stand for a key --------------------------------------------------------------
def add_run_flags(parser, steps: str, batch_size: str, device: str) -> None:
    """--steps, --batch-size and --device: the flags `tacdex pretrain` and `tacdex train` share for
    their most-set keys. Each help text names the key its flag sets (as `--set` would); pair the
    flags with their keys in `apply_flags`."""
    parser.add_argument("--steps", type=int, help=steps)
    parser.add_argument("--batch-size", type=int, help=batch_size)
    parser.add_argument("--device", help=f"{device}: auto (a CUDA device where torch sees one, else the CPU), cpu, "
                                         "cuda, cuda:N")


def apply_flags(cfg: C, args, flag_keys: Iterable[tuple[str, str]], overrides: Iterable[str]) -> C:
    """`cfg` (changed in place) with each flag of `args` that stands for a config key set:
    `flag_keys` pairs the flag's argparse dest with its key; a flag not given is None. A `--set`
    (in `overrides`) of the same key to another value is refused: which should win is not for
    the code to guess."""
    sets = dict(split_override(item) for item in overrides)  # the last --set of a key is the one applied
    for dest, key in flag_keys:
        value = getattr(args, dest)
        if value is None:
            continue
        text = sets.get(key)
        if text is not None and parse_value(text) != value and text.strip() != str(value):
            raise InputError(f"--{dest.replace('_', '-')} {value} and --set {key}={text.strip()} disagree; give one of them")
        set_key(cfg, key, value)
    return cfg


def to_plain(x: Any) -> Any:
    """A config (or part of one) as JSON types: dataclasses as dicts, tuples as lists."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, Mapping):
        return {k: to_plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_plain(v) for v in x]
    return x


def from_dict(cls: type[C], d: Mapping | None) -> C:
    """A `cls` from its `to_plain` form (a saved config.json), every value converted as an
    override's is; fields it lacks keep their defaults, retired ones at their default are
    dropped, unknown ones are refused."""
    cfg = cls()
    _update(cfg, d or {}, "", cls)
    return cfg


def _update(node, d: Mapping, prefix: str, root: type) -> None:
    if not isinstance(d, Mapping):
        raise ValueError(f"{prefix[:-1] or 'the config'} must be a mapping of keys, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(node)}
    for k, v in d.items():
        key = prefix + k
        if k not in names:
            if drop_retired(root, key, v):
                continue
            raise _unknown(key, node, prefix)
        cur = getattr(node, k)
        if dataclasses.is_dataclass(cur):
            _update(cur, v, key + ".", root)
        else:
            setattr(node, k, coerce(_hints(type(node))[k], v, key))
