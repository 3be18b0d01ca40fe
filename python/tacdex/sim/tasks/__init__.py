"""The paper's four tasks in simulation, with scripted experts on privileged state, plus
`sort` (weigh a block by touch and sort it by weight; its expert decides by touch).

`TASKS` maps a name to its class; `TaskEnv(task)` is the environment (observations and
actions in the real system's format, see `base`), `run_episode(task, seed)` a rollout of the
expert, `tacdex sim demos` writes expert demonstrations as MCAP logs."""
from __future__ import annotations

from .base import CONTROL_HZ, STEP_LIMIT, EpisodeResult, Task, TaskEnv, run_episode
from .assembly import Assembly
from .flip import Flip
from .open_box import OpenBox
from .reorient import Reorient
from .sort import Sort

TASKS: dict[str, type[Task]] = {"open_box": OpenBox, "reorient": Reorient, "flip": Flip, "assembly": Assembly, "sort": Sort}


def make_task(name: str, variant: str | None = None) -> Task:
    """The task `name` with its training object, or with the unseen-object `variant`."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}: choose from {', '.join(TASKS)}")
    cls = TASKS[name]
    if variant is None:
        return cls()
    if variant not in cls.unseen:
        raise ValueError(f"task {name!r} has no unseen variant {variant!r} (has {sorted(cls.unseen)})")
    return cls(**cls.unseen[variant])


__all__ = ["Assembly", "Flip", "OpenBox", "Reorient", "Sort", "CONTROL_HZ", "STEP_LIMIT", "TASKS", "EpisodeResult", "Task", "TaskEnv", "make_task", "run_episode"]
