"""The state of a training run directory, shared by `tacdex pretrain` and `tacdex train`.

The rule, the same for both commands:

* A directory holds a run when its checkpoint (``last.pt`` / ``latest.pt``) exists.
* Without ``--resume`` (``resume=False``), a directory that holds a run is refused: a new
  run never overwrites one silently.
* With ``--resume`` (``resume=True``) the checkpoint must exist, and its settings must match
  the requested ones, except those that only change how the run is executed or reported
  (threads, progress, how often it logs, evaluates or saves). Otherwise the error lists each
  setting that differs, saved and requested, and nothing in the directory is touched.
* ``resume=None`` (the Python API's default; the bench relies on it to pick up a killed
  stage) continues a matching run if there is one and starts one otherwise.
* Temporary files of an earlier process that was killed while saving are removed first.

A resumed run prints ``resumed from step N``.

Files are read without running anything in them (a policy or a checkpoint may come from
someone else): checkpoints through `load_torch_file` (``torch.load(weights_only=True)``: tensors,
plain containers, numbers and strings only), saved models through `read_model_dir` and
`load_model_weights` (safetensors beside a JSON config, which hold no code).
"""
from __future__ import annotations

import json
import os
import pickle
import re
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

from .errors import InputError, MissingInputError, RunStateError

# Every atomic write goes through a temporary name of this form: ".NAME.tmpPID" (or
# ".STEM.tmpPID.SUFFIX" where a writer picks the format from the suffix), so that the temporary
# files of a killed process can be recognised, and their owner checked, afterwards.
_TEMP_RE = re.compile(r"^\.?.+\.tmp(?P<pid>\d+)(\.[A-Za-z0-9]+)?$")
# a saved model's directory (`save_model_dir`), named as LeRobot names them
MODEL_FILE, CONFIG_FILE = "model.safetensors", "config.json"


def temp_path(path: str | os.PathLike, keep_suffix: bool = False, pid: int | None = None) -> Path:
    """The temporary name `path` is written under by this process (or process `pid`: a
    reader that follows another process's writing, e.g. `tacdex.view.live`)."""
    path = Path(path)
    pid = os.getpid() if pid is None else int(pid)
    if keep_suffix:
        return path.with_name(f".{path.stem}.tmp{pid}{path.suffix}")
    return path.with_name(f".{path.name}.tmp{pid}")


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Give a finished temporary (named by `temp_path`) its final name, in one rename. For
    writers that fill the temporary over time (a recording kept or discarded at its end) and
    so cannot hand `atomic_write` one callable."""
    os.replace(tmp, path)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any], keep_suffix: bool = False) -> None:
    """`write(tmp)` creates the file at a temporary name beside `path`, which is then renamed
    to `path`: a reader or a kill sees the old file or the new one, never half of one. The one
    place the project writes files this way; keep_suffix for writers that pick the format
    from the name."""
    path = Path(path)
    tmp = temp_path(path, keep_suffix)
    try:
        write(tmp)
        publish(tmp, path)
    except BaseException:
        # a failed write (disk full, an interrupt) must not leave a partial file behind
        tmp.unlink(missing_ok=True)
        raise


def atomic_save(obj, path: str | os.PathLike) -> None:
    """torch.save, synced before the rename (checkpoints must survive a power cut too)."""
    import torch

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())

    atomic_write(path, write)


def atomic_write_text(text: str, path: str | os.PathLike) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def atomic_write_bytes(data: bytes, path: str | os.PathLike) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_json(obj: Any, path: str | os.PathLike) -> None:
    """obj as indented JSON with a final newline (the one JSON layout of every file written)."""
    atomic_write_text(json.dumps(obj, indent=2) + "\n", path)


def save_figure(fig, path: str | os.PathLike, **kw) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, **kw), keep_suffix=True)


def replace_directory(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Move the finished directory `tmp` to `path`, replacing any directory there. Two
    directories cannot be swapped in one rename, so the old one is first renamed aside (to a
    temporary name that `remove_stale_temporaries` recognises if a kill falls in between)."""
    path = Path(path)
    if not path.exists():
        os.replace(tmp, path)
        return
    old = temp_path(path.with_name(path.name + ".old"))
    os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Remove the temporary files (and half-built cache directories) in `directory` left by
    processes that no longer run; those of live processes (a concurrent writer) are kept."""
    d = Path(directory)
    removed = []
    if not d.is_dir():
        return removed
    for p in d.iterdir():
        m = _TEMP_RE.match(p.name)
        if not m or _pid_alive(int(m["pid"])):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed


def flatten(d: Mapping, prefix: str = "") -> dict[str, Any]:
    """{"optim": {"lr": 1}} -> {"optim.lr": 1}; lists and tuples compare as lists."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = list(v) if isinstance(v, tuple) else v
    return out


def setting_differences(saved: Mapping, requested: Mapping, ignore: Iterable[str] = ()) -> list[tuple[str, Any, Any]]:
    """(key, saved, requested) for every flattened setting that differs, `ignore` left out."""
    a, b, skip = flatten(saved), flatten(requested), set(ignore)
    missing = object()
    return [(k, a.get(k, missing), b.get(k, missing)) for k in sorted(set(a) | set(b))
            if k not in skip and a.get(k, missing) != b.get(k, missing)]


def _show(v) -> str:
    return "(absent)" if type(v) is object else json.dumps(v, default=str)


def _legacy_numpy_globals() -> list:
    """What checkpoints written before plain RNG states (`numpy_rng_state`) hold beyond plain
    types: numpy's MT19937 key (an ndarray of uint32) and numpy scalars. Rebuilding an array or
    a scalar from its bytes runs no code of the file's choosing; allowed only so that runs and
    policies saved before stay usable (new files hold none of these)."""
    import numpy as np

    try:
        from numpy._core import multiarray  # numpy 2
    except ImportError:  # numpy 1
        from numpy.core import multiarray
    # the dtypes' own classes too: an array's or a scalar's dtype is rebuilt through them
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype,
            *(type(np.dtype(t)) for t in (np.uint32, np.int64, np.float64))]


def _what_was_refused(path: str | os.PathLike, err: Exception) -> str:
    """What made torch refuse `path` under weights_only=True: the functions and classes in
    its pickle (read from its opcodes, not run), else the one torch's message names."""
    import torch

    try:
        with torch.serialization.safe_globals(_legacy_numpy_globals()):
            found = sorted(torch.serialization.get_unsafe_globals_in_checkpoint(os.fspath(path)))
    except Exception:  # noqa: BLE001 - a file torch cannot scan (not its zip format): its message says
        found = []
    if found:
        return ", ".join(found)
    m = re.search(r"GLOBAL ([\w.]+)|got <class '([\w.]+)'>", str(err))
    return (m[1] or m[2]) if m else "an object that is not a tensor or a plain value"


def load_torch_file(path: str | os.PathLike, what: str, damaged_hint: str = "") -> Any:
    """A file written by `torch.save`, read without running anything in it (weights_only=True:
    tensors, plain containers, numbers and strings). A file holding anything else (a class, a
    function: what an unpickled object runs) is refused with an InputError naming the file and
    what it holds, before any of it runs; an unreadable file gets an InputError too, with
    `damaged_hint` appended."""
    import torch

    try:
        with torch.serialization.safe_globals(_legacy_numpy_globals()):
            return torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise InputError(f"{path}: refused to open: a {what} holds only tensors and plain values, this file holds "
                         f"{_what_was_refused(path, err)} (nothing in it was run)") from None
    except Exception as err:  # noqa: BLE001 - torch raises RuntimeError, EOFError... on a damaged file
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise InputError(f"{path}: unreadable {what} ({type(err).__name__}: {first}){damaged_hint}") from err


def load_checkpoint(path: Path, fmt: str) -> dict:
    ck = load_torch_file(path, "checkpoint", "; move it away to start the run again")
    if not isinstance(ck, dict) or ck.get("format") != fmt:
        raise InputError(f"{path} is not a {fmt} checkpoint")
    return ck


def numpy_rng_state() -> dict:
    """numpy's global RNG state in plain types (a checkpoint must load with weights_only=True):
    np.random.get_state's dict form with its MT19937 key as a list of ints."""
    import numpy as np

    state = np.random.get_state(legacy=False)
    return {**state, "state": {"key": state["state"]["key"].tolist(), "pos": int(state["state"]["pos"])},
            "has_gauss": int(state["has_gauss"]), "gauss": float(state["gauss"])}


def set_numpy_rng_state(state) -> None:
    """Restore what `numpy_rng_state` saved (or an older checkpoint's np.random.get_state tuple)."""
    import numpy as np

    if isinstance(state, dict):
        state = {**state, "state": {**state["state"], "key": np.asarray(state["state"]["key"], dtype=np.uint32)}}
    np.random.set_state(state)


def save_model_dir(path: str | os.PathLike, module, fmt: str, config: Mapping,
                   metadata: Optional[Mapping[str, str]] = None) -> None:
    """A model as LeRobot stores one: directory `path` with ``model.safetensors`` (the weights;
    `fmt` and `metadata` in its header) beside ``config.json`` (what builds the model). Neither
    holds code, so opening them runs nothing. Written to a temporary directory first, then put
    in place (`replace_directory`)."""
    from safetensors.torch import save_model

    path = Path(path)
    tmp = temp_path(path)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        save_model(module, str(tmp / MODEL_FILE), metadata={**(metadata or {}), "format": fmt})
        atomic_write_json(dict(config), tmp / CONFIG_FILE)
        replace_directory(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_model_dir(path: str | os.PathLike, fmt: str) -> tuple[dict, dict]:
    """(config, header metadata) of a directory `save_model_dir` wrote as `fmt`; InputError
    naming the file when it is not one."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    weights, config = path / MODEL_FILE, path / CONFIG_FILE
    for f in (weights, config):
        if not f.is_file():
            raise MissingInputError(f"{path}: no {f.name} (a saved model is a directory with {MODEL_FILE} and {CONFIG_FILE})")
    try:
        with safe_open(str(weights), framework="pt") as f:
            metadata = f.metadata() or {}
    except (SafetensorError, OSError) as err:
        raise InputError(f"{weights}: not a safetensors file ({err})") from None
    if metadata.get("format") != fmt:
        raise InputError(f"{weights} is not a {fmt} file (format {metadata.get('format')!r})")
    try:
        cfg = json.loads(config.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{config}: unreadable ({err})") from None
    if not isinstance(cfg, dict):
        raise InputError(f"{config}: expected a JSON object, found {type(cfg).__name__}")
    return cfg, metadata


def load_model_weights(module, path: str | os.PathLike) -> None:
    """Load `save_model_dir`'s weights into `module` (built from its config), every tensor
    matched by name and shape."""
    from safetensors import SafetensorError
    from safetensors.torch import load_model

    weights = Path(path) / MODEL_FILE
    try:
        load_model(module, str(weights), strict=True)
    except (RuntimeError, SafetensorError) as err:
        detail = " ".join(str(err).split())  # load_state_dict's message spans lines; the error is one
        raise InputError(f"{weights}: does not fit the model its {CONFIG_FILE} builds ({detail})") from None


def find_run(out_dir: str | os.PathLike, checkpoint: str, resume: Optional[bool], *, fmt: str,
             clean: bool = True) -> Optional[dict]:
    """The first half of the module's rule: the checkpoint in `out_dir` to continue from, or
    None to start at step 0; refuses a run already there unless `resume`. `clean`: remove stale
    temporaries first (one process of a DDP group does)."""
    out = Path(out_dir)
    if clean:
        remove_stale_temporaries(out)
    path = out / checkpoint
    if not path.exists():
        if resume:
            raise MissingInputError(f"{path}: no checkpoint to resume from; start the run without --resume")
        return None
    ck = load_checkpoint(path, fmt)
    if resume is False:
        raise RunStateError(f"{out} already holds a run (checkpoint {checkpoint} at step {ck.get('step')}); "
                            f"pass --resume to continue it, or choose another output directory")
    return ck


def check_settings(ck: Mapping, path: str | os.PathLike, saved: Mapping, config: Mapping, ignore: Iterable[str] = (),
                   inputs: Optional[Mapping] = None) -> None:
    """The second half: a checkpoint continues only with the settings it was trained with.
    `saved` is its config and `config` the requested one, as dicts (the saved one read through
    the config class, so that a field added since gets its default rather than counting as a
    difference); `inputs` what else decides the run (the data's size, the number of
    processes), which the checkpoint keeps under "inputs"."""
    path = Path(path)
    saved_inputs = ck.get("inputs") or {}
    diffs = setting_differences(saved, config, ignore)
    # checkpoints written before "inputs" existed lack them: only what both record is compared
    diffs += [(f"inputs.{k}", saved_inputs[k], v) for k, v in (inputs or {}).items()
              if k in saved_inputs and saved_inputs[k] != v]
    if diffs:
        listed = "; ".join(f"{k}: {_show(a)} saved, {_show(b)} now" for k, a, b in diffs)
        raise RunStateError(f"{path} was trained with other settings ({listed}); resume with the saved settings "
                            f"(e.g. --config {path.parent / 'config.json'}) or choose another output directory")


def announce_resume(ck: Mapping, total_steps: int) -> None:
    step = int(ck["step"])
    tail = "; already finished" if step >= total_steps else f" of {total_steps}"
    print(f"resumed from step {step}{tail}", flush=True)

