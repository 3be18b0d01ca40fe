"""The paper's four tasks in simulation, with scripted experts on privileged state.

`TASKS` maps a name to its class; `TaskEnv(task)` is the environment (observations and
actions in the real system's format, see `base`), `run_episode(task, seed)` a rollout of the
expert, `tacdex sim demos` writes expert demonstrations as MCAP logs."""
from __future__ import annotations

from .base import CONTROL_HZ, STEP_LIMIT, EpisodeResult, Task, TaskEnv, run_episode
from .open_box import OpenBox

TASKS: dict[str, type[Task]] = {"open_box": OpenBox}
try:
    from .reorient import Reorient

    TASKS["reorient"] = Reorient
except ImportError:  # pragma: no cover
    pass
for _mod, _cls in (("flip", "Flip"), ("assembly", "Assembly")):
    try:
        import importlib

        TASKS[_mod] = getattr(importlib.import_module(f"{__name__}.{_mod}"), _cls)
    except (ImportError, AttributeError):
        pass


def make_task(name: str) -> Task:
    try:
        return TASKS[name]()
    except KeyError:
        raise ValueError(f"unknown task {name!r}: choose from {', '.join(TASKS)}") from None


__all__ = ["CONTROL_HZ", "STEP_LIMIT", "TASKS", "EpisodeResult", "Task", "TaskEnv", "make_task", "run_episode"]
