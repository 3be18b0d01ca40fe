"""The paper's four tasks in simulation, with scripted experts on privileged state, plus two
touch tasks whose experts decide by touch: `sort` (weigh a block, sort it by weight) and
`ridge` (feel which way a hidden ridge runs under the thumb, sort by that; the mass is a
distractor).

`TASKS` maps a name to its class; `TaskEnv(task)` is the environment (observations and
actions in the real system's format, see `base`), `run_episode(task, seed)` a rollout of the
expert, `tacdex sim demos` writes expert demonstrations as MCAP logs.

The registry names each task's module, and a class loads (with MuJoCo) on first use, so the
command parsers can list the tasks without importing the simulator."""
from __future__ import annotations

import importlib

#: task name -> (module, class): the one list of tasks
_REGISTRY = {"open_box": ("open_box", "OpenBox"), "reorient": ("reorient", "Reorient"), "flip": ("flip", "Flip"),
             "assembly": ("assembly", "Assembly"), "sort": ("sort", "Sort"),
             "ridge": ("ridge", "Ridge")}
TASK_NAMES = tuple(_REGISTRY)
_BASE = ("CONTROL_HZ", "STEP_LIMIT", "EpisodeResult", "Task", "TaskEnv", "run_episode", "policy_obs")
_CLASSES = {cls: mod for mod, cls in _REGISTRY.values()}


def task_class(name: str):
    if name not in _REGISTRY:
        raise ValueError(f"unknown task {name!r}: choose from {', '.join(TASK_NAMES)}")
    mod, cls = _REGISTRY[name]
    return getattr(importlib.import_module(f".{mod}", __name__), cls)


def make_task(name: str, variant: str | None = None):
    """The task `name` with its training object, or with the unseen-object `variant`."""
    cls = task_class(name)
    if variant is None:
        return cls()
    if variant not in cls.unseen:
        raise ValueError(f"task {name!r} has no unseen variant {variant!r} (has {sorted(cls.unseen)})")
    return cls(**cls.unseen[variant])


def __getattr__(name: str):
    if name == "TASKS":  # name -> class, every task loaded
        return {n: task_class(n) for n in TASK_NAMES}
    if name in _BASE:
        return getattr(importlib.import_module(".base", __name__), name)
    if name in _CLASSES:
        return getattr(importlib.import_module(f".{_CLASSES[name]}", __name__), name)
    raise AttributeError(f"module 'tacdex.sim.tasks' has no attribute {name!r}")


__all__ = [*_CLASSES, *_BASE, "TASKS", "TASK_NAMES", "make_task", "task_class"]
