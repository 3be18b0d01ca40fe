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

What a preset, a method or a bench scale changes in a config is a `Patch`: typed (key, value)
pairs, each read against the config class's keys and types when the patch is built (a
misspelt key fails where it is written, not when a run applies it). Code writes patches as
pairs; the ``KEY=VALUE`` text is for the command line, and for a patch in a saved config,
which is written as its texts (`Patch.texts`) and reads back to the same patch.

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
from typing import Any, ClassVar, Iterable, Mapping, NamedTuple, TypeVar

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


def read_item(item) -> tuple[str, Any, str | None]:
    """(key, value, its text or None) of one setting: ``KEY=VALUE`` text or a (key, value) pair."""
    if isinstance(item, str):
        key, text = split_override(item)
        return key, parse_value(text), text
    if isinstance(item, (list, tuple)) and len(item) == 2 and isinstance(item[0], str):
        return item[0], item[1], None
    raise ValueError(f"a setting is KEY=VALUE text or a (key, value) pair, got {item!r}")


def format_value(value: Any) -> str:
    """`value` as override text that `parse_value` reads back to it."""
    if value is None or isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str) and value == value.strip() and parse_value(value) == value:
        return value
    return repr(value)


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
    if origin is typing.Literal:  # a choice of texts is text here; the config's validate names the choices
        origin = str if all(isinstance(a, str) for a in typing.get_args(base)) else Any
    if isinstance(origin, type) and issubclass(origin, Patch) and value is not None:
        return origin.read(value, key)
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
            of = typing.get_args(base)
            return {k: coerce(of[1], v, f"{key}[{k!r}]") for k, v in value.items()} if of else dict(value)
    else:
        return value
    name = getattr(origin, "__name__", str(origin))
    raise ValueError(f"{key} is a{'n' if name[0] in 'aeiou' else ''} {name}{' or none' if nullable else ''}, "
                     f"got {text.strip() if text is not None else repr(value)}")


def _class(cfg) -> type:
    return cfg if isinstance(cfg, type) else type(cfg)


def _is_section(hint) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def keys_of(cfg, prefix: str = "") -> list[str]:
    """Every settable key of `cfg` (a config or its class), dotted, in field order."""
    out = []
    cls = _class(cfg)
    for f in dataclasses.fields(cls):
        hint = _hints(cls)[f.name]
        if _is_section(hint):
            out += keys_of(hint, f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def _unknown(key: str, cls: type, prefix: str) -> ValueError:
    names = [f"{prefix}{f.name}" + (".*" if _is_section(_hints(cls)[f.name]) else "") for f in dataclasses.fields(cls)]
    where = f" in {prefix[:-1]}" if prefix else ""
    return ValueError(f"unknown config key {key!r}; valid keys{where}: {', '.join(names)}")


def _typed(cls: type, key: str, value: Any, text: str | None) -> tuple[int, Any]:
    """(how many of dotted `key`'s parts are fields of config class `cls` and its sections,
    `value` as the last of them declares it). Parts past a dict field name an entry of that
    dict (encoder options): its value is typed by the dict's value type where it declares one
    and the entry is one level down, and kept as it is otherwise."""
    parts = key.split(".")
    node, prefix = cls, ""
    for i, name in enumerate(parts):
        if name not in {f.name for f in dataclasses.fields(node)}:
            raise _unknown(key, node, prefix)
        hint = _hints(node)[name]
        last = i == len(parts) - 1
        if _is_section(hint):
            if last:
                raise ValueError(f"{key} is a section; set one of its keys: {', '.join(keys_of(hint, key + '.'))}")
            node, prefix = hint, f"{prefix}{name}."
        elif last:
            return i + 1, coerce(hint, value, key, text)
        elif (typing.get_origin(hint) or hint) is dict:
            of = typing.get_args(hint)
            return i + 1, coerce(of[1], value, key, text) if of and i + 2 == len(parts) else value
        else:
            raise _unknown(key, node, prefix)
    raise AssertionError("unreachable: the last part returns")


def typed_value(cls: type, key: str, value: Any, text: str | None = None) -> Any:
    """`value` as the config class `cls` declares its dotted `key`, what `set_key` would store,
    or ValueError naming an unknown key or a wrong type; no config is built."""
    return _typed(cls, key, value, text)[1]


def set_key(cfg, key: str, value: Any, text: str | None = None) -> None:
    """Set the field at dotted `key` of `cfg` (in place) to `value` as its declared type. A key
    that goes on past a dict field sets an entry of that dict (encoder options)."""
    if drop_retired(type(cfg), key, value):
        return
    n, typed = _typed(type(cfg), key, value, text)
    parts = key.split(".")
    node = functools.reduce(getattr, parts[:n - 1], cfg)
    if n == len(parts):
        setattr(node, parts[-1], typed)
        return
    entries = getattr(node, parts[n - 1])
    for p in parts[n:-1]:
        entries = entries.setdefault(p, {})
    entries[parts[-1]] = typed


class Patch(tuple):
    """Settings of a config, as (key, value) pairs that `set_key` applies in order. A subclass
    names the config class in `target`; building one reads each item (a pair, or ``KEY=VALUE``
    text) against that class's keys and types and keeps the typed value, so an unknown key or a
    wrong type is refused where the patch is written. A retired key at its default is dropped."""

    target: ClassVar[type]

    def __new__(cls, *items):
        pairs = []
        for item in items:
            key, value, text = read_item(item)
            if not drop_retired(cls.target, key, value):
                pairs.append((key, typed_value(cls.target, key, value, text)))
        return super().__new__(cls, pairs)

    def __getnewargs__(self):  # a copy or an unpickled one is built from its pairs
        return tuple(self)

    def __add__(self, other: Iterable) -> "Patch":
        return type(self)(*self, *other)

    def __repr__(self) -> str:
        return type(self).__name__ + tuple.__repr__(self)

    @classmethod
    def read(cls, value: Any, key: str) -> "Patch":
        """A patch from a field's value as a config or an override gives it: a patch, pairs,
        ``KEY=VALUE`` texts, or text of comma-separated ones; errors name the field `key`."""
        items = tuple(x.strip() for x in value.split(",") if x.strip()) if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)):
            raise ValueError(f"{key} is a tuple of settings (KEY=VALUE texts or (key, value) pairs), got {value!r}")
        try:
            return cls(*items)
        except ValueError as err:
            raise type(err)(f"{key}: {err}") from err

    def apply(self, cfg: C) -> C:
        """`cfg`, changed in place."""
        for key, value in self:
            set_key(cfg, key, value)
        return cfg

    def texts(self) -> list[str]:
        """The pairs as ``KEY=VALUE`` texts, which read back to this patch."""
        return [f"{key}={format_value(value)}" for key, value in self]


def apply_overrides(cfg: C, items: Iterable, root: str | None = None) -> C:
    """A copy of `cfg` with the settings `items` (``KEY=VALUE`` texts or (key, value) pairs)
    applied in order. With `root`, keys are written ``root.KEY`` (the BYOL options are
    ``byol.steps``, ...)."""
    new = copy.deepcopy(cfg)
    for item in items:
        key, value, text = read_item(item)
        path = key
        if root is not None:
            head, dot, path = key.partition(".")
            if head != root or not dot:
                raise ValueError(f"unknown config key {key!r}; valid keys: {', '.join(f'{root}.{k}' for k in keys_of(cfg))}")
        set_key(new, path, value, text)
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
    if isinstance(x, Patch):
        return x.texts()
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
            raise _unknown(key, type(node), prefix)
        cur = getattr(node, k)
        if dataclasses.is_dataclass(cur):
            _update(cur, v, key + ".", root)
        else:
            setattr(node, k, coerce(_hints(type(node))[k], v, key))
