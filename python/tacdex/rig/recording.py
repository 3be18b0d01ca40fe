"""One episode of a rig written as a tacdex MCAP log in the sim demos' topics and format
(docs/log_format.md; `tacdex.sim.tasks.demos.write_demo`), so that `read_episode`,
`tacdex train`, `tacdex view` and the LeRobot export read it unchanged:

| topic | what | stamp |
|---|---|---|
| /joint_states | measured joints (driver order), velocity, current (mA) as effort | the hand's reading |
| /tactile/<sensor> | raw counts (less the tare's offset, `tactile_tare` in the metadata): every block the adapter received (PaXini: about 30 Hz a pad), else the newest | the block's own stamp |
| /tactile_read | an adapter that keeps every block: the step's tactile read (tacdex.Action), each sensor's newest block's age at it, ms (-1: none yet) | the read (`TactileFrame.read_ns`) |
| /wrist_pose | measured wrist position + wxyz quaternion (tacdex.Action) | the arm's reading |
| /camera/<name> | RGB frame, PNG (encoded on the recorder's thread) | the frame's arrival |
| /depth/<name> | the camera's depth, aligned to its colour: 16-bit grey PNG of `scale_m` units (the camera's own, e.g. the RealSense's Z16 scale), 0 = no reading | the frame's arrival |
| /action | the commanded action as sent (wrist 7 + joints) | when it was sent |
| /action_chunk | deploy: a chunk the policy sampled (`write_chunk`) | the step's send |

Every stamp is the rig's one clock, shifted once per episode to the Unix epoch (the log
format's time base), so the streams keep their exact spacing.

Atomicity: the episode is written under a temporary name beside `path`
(`tacdex.runstate.temp_path`, which `*.mcap` globs skip) by `tacdex_core.Recorder`, whose
thread closes a chunk at least every 0.5 s. `finish(keep=True)` completes the file and
renames it to `path`; `finish(keep=False)` deletes it. So a `*.mcap` in a demos directory
is always a finished episode, a fault that reaches `finish` keeps everything up to it, and
a killed process leaves a temporary file readable up to its last chunk."""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Optional

import numpy as np

from tacdex.io import TACTILE_READ_TOPIC, WRIST_POSE_TOPIC
from tacdex.runstate import publish, temp_path

from .commands import ACTION_NAMES_WRIST, RigAction, SentAction
from .rig import Rig
from .states import RigObservation, TactileBlock


#: The depth unit of a camera that reports none (m): 1 mm, 65.5 m at most.
DEPTH_SCALE_M = 0.001


def camera_name(rig: Rig) -> str:
    """The camera's name in the log (/camera/<name>): the simulated view's name (the sim
    demos' "diagonal"), else the adapter's."""
    cam = rig.camera
    if cam is None:
        return ""
    config = getattr(cam, "config", None)
    if type(cam).__name__ == "SimCamera":
        from tacdex.sim.model import DEFAULT_CAMERA

        return config.camera or DEFAULT_CAMERA
    return type(cam).__name__.removesuffix("Camera").lower() or "camera"


def camera_metadata(rig: Rig) -> dict[str, str]:
    """The camera's intrinsics (JSON), where its SDK reports them: what a lab needs to relate
    the logged frames to the scene."""
    intrinsics = getattr(rig.camera, "intrinsics", None)
    return {} if intrinsics is None else {"camera_intrinsics": json.dumps(dataclasses.asdict(intrinsics))}


def tare_metadata(rig: Rig) -> dict[str, str]:
    """The tactile tare's offset (JSON), where one was taken: the log's counts are the pads'
    readings less it, and a reader can add it back."""
    tare = getattr(rig.tactile, "tared", None)
    if tare is None:
        return {}
    return {"tactile_tare": tare.as_json(list(rig.tactile.sensor_names), list(rig.hand_model.sensor_taxels))}


class EpisodeLog:
    def __init__(self, path: str | os.PathLike, rig: Rig, metadata: dict[str, str]):
        import tacdex_core

        self.path = Path(path)
        self.tmp = temp_path(self.path)
        self.hand = rig.hand_model
        self.joint_names = list(rig.hand.joint_names)
        self.action_names = list(ACTION_NAMES_WRIST) + self.joint_names
        self.sensor_names = list(self.hand.sensor_names)
        self._taxel_splits = np.cumsum([int(k) for k in self.hand.taxels_per_sensor])[:-1]
        self.camera = camera_name(rig)
        # depth is logged in the camera's own units (lossless for a RealSense's Z16), else mm
        self.depth_scale_m = float(getattr(rig.camera, "depth_scale", 0.0) or DEPTH_SCALE_M)
        # rig clock -> Unix epoch, once: the streams keep their spacing on the one clock
        self.epoch_offset_ns = time.time_ns() - rig.clock.now_ns()
        from .dryrun import is_dry_run

        # a dry run's /action is what would have been sent: the log says nothing was
        dry = {"dry_run": "true"} if is_dry_run(rig) else {}
        self.metadata = {"hand": self.hand.name, "sensors": ",".join(self.sensor_names),
                         **camera_metadata(rig), **tare_metadata(rig), **dry, **{str(k): str(v) for k, v in metadata.items()}}
        self._sensor_last = np.zeros(len(self.sensor_names), dtype=np.int64)
        self.steps = 0
        self._rec = tacdex_core.Recorder(str(self.tmp), sensor_names=self.sensor_names,
                                         sensor_taxels=[int(k) for k in self.hand.taxels_per_sensor],
                                         metadata=self.metadata)

    def _t(self, t_ns: int) -> int:
        return int(t_ns) + self.epoch_offset_ns

    def write_step(self, obs: RigObservation, sent: SentAction, requested: RigAction) -> None:
        """One control step: what was observed and the action sent on it (a BC pair)."""
        rec = self._rec
        h = obs.hand
        rec.write_joints(self.joint_names, h.position.tolist(), t_ns=self._t(h.t_ns), velocity=h.velocity.tolist(),
                         effort=h.current_ma.tolist())
        if obs.tactile is not None:
            # every block the adapter received since the last step (the pads' full rate), else
            # each sensor's newest
            blocks = obs.tactile.blocks or [
                TactileBlock(i, int(t), c) for i, (t, c) in
                enumerate(zip(obs.tactile.sensor_t_ns, np.split(obs.tactile.counts, self._taxel_splits)))]
            for b in blocks:
                if b.t_ns > 0 and b.t_ns > self._sensor_last[b.sensor]:  # a sensor with no new block adds nothing
                    rec.write_tactile(self.sensor_names[b.sensor], b.counts, t_ns=self._t(b.t_ns))
                    self._sensor_last[b.sensor] = b.t_ns
            if obs.tactile.blocks:
                self._write_tactile_read(obs.tactile, blocks)
        if obs.arm is not None:
            rec.write_action(obs.arm.pose7.tolist(), t_ns=self._t(obs.arm.t_ns), names=list(ACTION_NAMES_WRIST),
                             topic=WRIST_POSE_TOPIC)
        if obs.camera is not None:
            rec.write_image(self.camera, np.ascontiguousarray(obs.camera.color), t_ns=self._t(obs.camera.t_ns))
            if obs.camera.depth is not None:
                rec.write_depth(self.camera, obs.camera.depth, t_ns=self._t(obs.camera.t_ns), scale_m=self.depth_scale_m)
        rec.write_action(sent.vector(requested).tolist(), t_ns=self._t(sent.t_ns), names=self.action_names)
        self.steps += 1

    def _write_tactile_read(self, frame, blocks) -> None:
        """When this step read its touch (/tactile_read), where the adapter keeps every block
        (the simulator's one block a step is stamped as its joints: nothing to tell apart):
        `read_episode` gives the step each sensor's newest block at or before it, the frame
        the policy had, not a block that came in after the read (while the joints were
        read). A frame without its read time (built by hand) is read at its newest block."""
        stamps = np.asarray(frame.sensor_t_ns, dtype=np.int64)
        read_ns = int(frame.read_ns) or max(int(stamps.max(initial=0)), max((int(b.t_ns) for b in blocks), default=0))
        if read_ns <= 0:
            return
        age_ms = np.where(stamps > 0, (read_ns - stamps) / 1e6, -1.0)
        self._rec.write_action(age_ms.tolist(), t_ns=self._t(read_ns), names=self.sensor_names, topic=TACTILE_READ_TOPIC)

    def write_action(self, topic: str, t_ns: int, values: np.ndarray) -> None:
        """Another action-shaped stream (tacdex.Action, the action's names) on `topic`."""
        self._rec.write_action(np.asarray(values, float).tolist(), t_ns=self._t(t_ns), names=self.action_names, topic=topic)

    def write_chunk(self, t_ns: int, chunk: np.ndarray) -> None:
        """A policy's predicted action chunk (steps, action dim), sampled at t_ns, on the
        viewer's /action_chunk topic (`tacdex.view.source`)."""
        from tacdex.view.source import ACTION_CHUNK_TOPIC, chunk_names

        chunk = np.asarray(chunk, float)
        self._rec.write_action(chunk.ravel().tolist(), t_ns=self._t(t_ns), names=chunk_names(self.action_names, len(chunk)),
                               topic=ACTION_CHUNK_TOPIC)

    def flush(self) -> None:
        """Block until every step so far is in a closed chunk on the OS."""
        self._rec.flush()

    def finish(self, keep: bool, metadata: Optional[dict[str, str]] = None) -> Optional[Path]:
        """Complete the log (with `metadata` added to the episode's) and rename it to `path`,
        or delete it. Returns the kept path."""
        if self._rec is None:
            return self.path if self.path.exists() else None
        try:
            if keep and metadata:
                self.metadata |= {str(k): str(v) for k, v in metadata.items()}
                self._rec.set_metadata("episode", self.metadata)
        finally:
            self._rec.close()
            self._rec = None
        if keep:
            publish(self.tmp, self.path)
            return self.path
        self.tmp.unlink(missing_ok=True)
        return None
