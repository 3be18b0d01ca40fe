"""`tacdex teleop --view`: what the rig measures on each teleoperation step, shown live with
the entities of `tacdex view` (`tacdex.view.live.LiveView`). Teleop writes no log to follow,
so each step's reading goes to the viewer from the loop itself, one frame at a time (the
camera's frame as it is, not encoded); that time is the loop's (it shows in its overruns)."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import numpy as np

from tacdex.io import Episode

from .commands import ACTION_NAMES_WRIST
from .recording import camera_name
from .rig import Rig
from .states import RigObservation


class RigView:
    def __init__(self, rig: Rig, target: Optional[Path], kind: str):
        from tacdex.view.live import LiveView

        self.rig, self.kind = rig, kind
        self.hand = rig.hand_model
        self.view = LiveView(self.hand, target, kind.replace(" ", "_"))
        self.joint_names = list(rig.hand.joint_names)
        self.action_names = list(ACTION_NAMES_WRIST) + self.joint_names
        self.camera = camera_name(rig)
        self.epoch_offset_ns = time.time_ns() - rig.clock.now_ns()  # rig clock -> the viewer's wall-clock timeline

    def step(self, obs: RigObservation, action: np.ndarray) -> None:
        """One frame: the observation and the action commanded on it."""
        from tacdex.view.source import ViewSource

        hand = self.hand
        counts = obs.tactile.counts if obs.tactile is not None else np.zeros((int(hand.num_taxels), 3), np.int16)
        ep = Episode(
            timestamps=np.array([obs.t_ns + self.epoch_offset_ns], dtype=np.int64), joint_names=self.joint_names,
            joints=obs.hand.position[None].astype(np.float64), sensor_names=list(hand.sensor_names),
            forces=np.asarray(counts, np.int16)[None], force_valid=np.full((1, hand.num_sensors), obs.tactile is not None),
            actions=np.asarray(action, np.float64)[None],
            images={self.camera: [np.ascontiguousarray(obs.camera.color)]} if obs.camera is not None else {},
            arm_pose=obs.arm.pose7[None].astype(np.float64) if obs.arm is not None else None,
            metadata={"episode": {"source": self.kind}},
        )
        self.view.add(ViewSource(path=Path(self.kind), episode=ep, action_names=self.action_names))

    def close(self) -> None:
        self.view.close()
