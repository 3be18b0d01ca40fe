"""A policy rollout written as a tacdex log (docs/log_format.md), for `tacdex view`.

The bench's evaluation saves outcomes only; `record_rollout` runs one more episode of a
policy through the same `rollout` (its `trace` hook) and writes what happened: joints,
raw counts, camera, the executed actions, the measured wrist pose, and every action chunk
the policy predicted (`/action_chunk`, at the step it was sampled). The bench's results
are untouched: nothing here runs unless asked.

    from tacdex.bench.trace import record_rollout
    record_rollout("runs/x/flip/ours/policy", "flip", seed=100, out="flip_100.mcap")
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from ..io import WRIST_POSE_TOPIC
from ..runstate import atomic_write
from ..view.source import ACTION_CHUNK_TOPIC

#: Log time of a rollout's first step (fixed, as the sim's logs: reproducible content).
EPOCH_NS = 1_700_000_000_000_000_000


class RolloutTrace:
    """`rollout(..., trace=RolloutTrace(...))`: each step's observation and action into a
    `tacdex_core.Recorder`; `watch(policy)` also logs the chunks its `predict_chunk` samples."""

    def __init__(self, path: str | Path, hand, metadata: dict[str, str], control_hz: float, camera: str = "diagonal"):
        import tacdex_core

        from ..sim.tasks.base import WRIST_ACTION_NAMES

        self.hand, self.camera = hand, camera
        self.period_ns = int(round(1e9 / control_hz))
        self.wrist_names = list(WRIST_ACTION_NAMES)
        self.action_names = self.wrist_names + list(hand.joint_names)
        self.rec = tacdex_core.Recorder(str(path), sensor_names=list(hand.sensor_names), metadata=metadata,
                                        sensor_taxels=list(hand.taxels_per_sensor))
        self.steps = 0
        self.chunks = 0
        self._chunk: Optional[np.ndarray] = None

    def watch(self, policy) -> None:
        """Log the chunks `policy.predict_chunk` returns (a policy without one has no chunks)."""
        predict = getattr(policy, "predict_chunk", None)
        if predict is None:
            return

        def predict_and_keep(*args, **kwargs):
            chunk = predict(*args, **kwargs)
            self._chunk = np.asarray(chunk, dtype=np.float64)
            return chunk

        policy.predict_chunk = predict_and_keep

    def __call__(self, env, obs: dict, action) -> None:
        t = EPOCH_NS + self.steps * self.period_ns
        rec = self.rec
        rec.write_joints(list(self.hand.joint_names), [float(v) for v in obs["joints"]], t_ns=t)
        rec.write_tactile(None, np.asarray(obs["tactile"], dtype=np.int16), t_ns=t)
        rec.write_action([float(v) for v in action], t_ns=t, names=self.action_names)
        rec.write_action([float(v) for v in obs["proprio"][:7]], t_ns=t, names=self.wrist_names, topic=WRIST_POSE_TOPIC)
        if obs.get("image") is not None:
            rec.write_image(self.camera, np.ascontiguousarray(obs["image"], dtype=np.uint8), t_ns=t)
        if self._chunk is not None:
            names = [f"{j}/{a}" for j in range(len(self._chunk)) for a in self.action_names]
            rec.write_action([float(v) for v in self._chunk.ravel()], t_ns=t, names=names, topic=ACTION_CHUNK_TOPIC)
            self._chunk = None
            self.chunks += 1
        self.steps += 1

    def close(self, outcome: Optional[dict] = None) -> None:
        if outcome is not None:
            self.rec.set_metadata("rollout", {k: v if isinstance(v, str) else json.dumps(v) for k, v in outcome.items()})
        self.rec.close()


def trace_rollout(env, policy, seed: int, out: str | Path, hold: int, metadata: Optional[dict] = None) -> dict:
    """Roll `policy` out in `env` on `seed` (the bench's `rollout`) and write the trace to
    `out` atomically; returns the outcome (as the bench records it) with `steps_logged` and
    `chunks_logged`."""
    from dataclasses import asdict

    from ..sim.tasks.base import CONTROL_HZ
    from ..tactile import as_hand
    from .rollout import rollout

    hand = as_hand(env.sim.config.hand)
    meta = {"source": "tacdex.bench rollout", "task": env.task.name, "seed": str(seed), "control_hz": str(CONTROL_HZ),
            **{k: str(v) for k, v in (metadata or {}).items() if v is not None}}
    result: dict = {}

    def write(tmp: Path) -> None:
        trace = RolloutTrace(tmp, hand, meta, CONTROL_HZ)
        trace.watch(policy)
        try:
            outcome = asdict(rollout(env, policy, seed, hold, trace=trace))
            result.update(outcome, steps_logged=trace.steps, chunks_logged=trace.chunks)
        finally:
            trace.close({k: result[k] for k in ("success", "cause", "steps")} if result else None)

    atomic_write(out, write)
    return result


def record_rollout(policy: str, task: str, seed: int, out: str | Path, variant: Optional[str] = None,
                   ablation: Optional[str] = None, step_limit: Optional[int] = None) -> dict:
    """Load a policy (a policy directory, or `replay:BUFFER`) as the bench does, roll it out once
    in `task` and write the trace to `out`. The policy loads first: a file that is refused is
    reported before the simulator starts."""
    from .rollout import EvalJob, load_policy, make_env

    job = EvalJob(task=task, label="trace", policy=str(policy), seeds=[int(seed)], out=str(out), ablation=ablation,
                  variant=variant, step_limit=step_limit)
    loaded = load_policy(job)
    env = make_env(task, variant, step_limit)
    try:
        return trace_rollout(env, loaded, int(seed), out, job.success_hold_steps,
                             {"policy": policy, "variant": variant, "ablation": ablation})
    finally:
        env.sim.close()
