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
"""
from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

from .errors import InputError, MissingInputError, RunStateError

# Every atomic write goes through a temporary name of this form: ".NAME.tmpPID" (or
# ".STEM.tmpPID.SUFFIX" where a writer picks the format from the suffix), so that the temporary
# files of a killed process can be recognised, and their owner checked, afterwards.
_TEMP_RE = re.compile(r"^\.?.+\.tmp(?P<pid>\d+)(\.[A-Za-z0-9]+)?$")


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


def load_checkpoint(path: Path, fmt: str) -> dict:
    import torch

    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - torch raises RuntimeError, EOFError, UnpicklingError... on a damaged file
        raise InputError(f"{path}: unreadable checkpoint ({type(err).__name__}: {err}); "
                         f"move it away to start the run again") from err
    if not isinstance(ck, dict) or ck.get("format") != fmt:
        raise InputError(f"{path} is not a {fmt} checkpoint")
    return ck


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

