"""`collect`: demonstration capture on a rig. A command source (teleoperation, the
simulator's scripted expert, a replayed log) drives the rig at the control rate; each
step's observation and the action sent on it are recorded as one episode log in the sim
demos' format (`recording.EpisodeLog`), so `tacdex train --data OUT` reads the directory
unchanged.

The operator's keys (`keys.KeySource`) frame the episodes: START begins one (the rig's
`begin_episode(seed)`: the simulator resets its scene), SUCCESS ends it as a success, STOP
ends it kept, DISCARD ends it deleted, QUIT ends the session. An episode also ends when
the command source finishes (success then comes from the simulator's success rule, on a
SimRig with a task) or at `max_steps`. Between episodes the rig is left alone (the hand
holds its last targets). OUT/demos.json lists the kept episodes, as `tacdex sim demos`
does."""
from __future__ import annotations

import json
import re
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

from tacdex.runstate import atomic_write_json

from .clock import Pacer
from .commands import CommandSource, send_action
from .keys import EpisodeKey, KeySource
from .recording import EpisodeLog
from .rig import Rig
from .safety import GuardedMotion, SafetyConfig, workspace_of_targets

ENDING_KEYS = (EpisodeKey.SUCCESS, EpisodeKey.STOP, EpisodeKey.DISCARD, EpisodeKey.QUIT)


@dataclass(frozen=True)
class CollectConfig:
    hz: float = 10.0  # control rate: the sim tasks' (tacdex.sim.tasks.base.CONTROL_HZ)
    episodes: int = 0  # stop after this many kept episodes; 0: until QUIT
    max_steps: int = 600  # an episode ends here (60 s at 10 Hz)
    seed: int = 0  # episode i (counting discarded ones) begins with seed + i
    source_name: str = ""  # what drove the rig, for the logs' metadata ("teleop", "expert", "replay")
    # the safety layer on every source's actions (not on a source with `guarded = False`: the
    # simulator's scripted expert); the workspace box: this one's, else the source's
    # `workspace(margin)` (a replayed log's range), else 0.2 m around where the wrist starts
    safety: Optional[SafetyConfig] = SafetyConfig()
    verbose: bool = True  # one line per episode on stderr


@dataclass(frozen=True)
class CollectedEpisode:
    file: str  # name in OUT; "" when discarded
    seed: int
    success: bool
    cause: str  # the key or event that ended it
    steps: int
    kept: bool


def sim_success(rig: Rig) -> Optional[bool]:
    """The simulated task's success rule, on a SimRig with a task; None elsewhere."""
    env = getattr(rig, "env", None)
    return None if env is None else bool(env.success())


def next_episode_index(out: Path) -> int:
    """Episodes continue the numbering of those already in OUT (a second session adds)."""
    found = [int(m.group(1)) for p in out.glob("episode_*.mcap") if (m := re.fullmatch(r"episode_(\d+)\.mcap", p.name))]
    return max(found) + 1 if found else 0


def collect(rig: Rig, source: CommandSource, keys: KeySource, out: str | Path,
            config: CollectConfig = CollectConfig()) -> list[CollectedEpisode]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index = next_episode_index(out)
    pacer = Pacer(rig.clock, config.hz)
    task = getattr(getattr(rig, "config", None), "task", "") or ""
    rig_name = str(getattr(rig.description, "path", "") or ("sim" if hasattr(rig, "sim") else "rig"))
    results: list[CollectedEpisode] = []
    attempts = 0
    log: Optional[EpisodeLog] = None
    motion: Optional[GuardedMotion] = None
    seed = config.seed

    def finish(cause: str, keep: bool, success: bool) -> None:
        nonlocal log, index
        meta = {"success": str(success).lower(), "cause": cause, "steps": str(log.steps)}
        path = log.finish(keep, meta)
        results.append(CollectedEpisode(path.name if path else "", seed, success, cause, log.steps, keep))
        if keep:
            index += 1
        if config.verbose:
            print(f"collect: episode seed {seed}: {cause}, {log.steps} steps, "
                  f"{'success' if success else 'no success'}, {path or 'discarded'}", file=sys.stderr)
        log = None

    def kept() -> int:
        return sum(r.kept for r in results)

    try:
        while not (config.episodes and kept() >= config.episodes):
            pressed = keys.poll()
            if log is None:
                if EpisodeKey.QUIT in pressed:
                    break
                if EpisodeKey.START not in pressed:
                    pacer.wait()
                    continue
                seed = config.seed + attempts
                attempts += 1
                rig.begin_episode(seed)
                source.begin(rig, seed)
                log = EpisodeLog(out / f"episode_{index:04d}.mcap", rig, {
                    "source": "tacdex collect", "commands": config.source_name, "task": task, "seed": str(seed),
                    "control_hz": str(config.hz), "rig": rig_name})
                motion = guarded_motion(rig, source, config)
                pacer.restart()
            ending = next((k for k in pressed if k in ENDING_KEYS), None)
            if ending is not None:
                finish(f"{ending.value} key", keep=ending is not EpisodeKey.DISCARD, success=ending is EpisodeKey.SUCCESS)
                if ending is EpisodeKey.QUIT:
                    break
                continue
            obs = rig.read()
            action = source.next(obs)
            if action is None:
                finish("source finished", keep=True, success=bool(sim_success(rig)))
                continue
            if motion is None:
                sent = send_action(rig, action)
            else:
                if motion.prepare(action, obs, pacer.wait):  # the approach to the first target
                    obs = rig.read()
                _, sent = motion.send(action, obs)
            log.write_step(obs, sent, action)
            if log.steps >= config.max_steps:
                finish("step limit", keep=True, success=bool(sim_success(rig)))
                continue
            pacer.wait()
    except BaseException as e:
        if log is not None:  # the log keeps everything up to the fault
            finish(f"fault: {type(e).__name__}: {e}", keep=True, success=False)
        raise
    finally:
        keys.close()
        write_index(out, results)
    return results


def guarded_motion(rig: Rig, source: CommandSource, config: CollectConfig) -> Optional[GuardedMotion]:
    """An episode's safety layer, or None for no guard (no config, or a source that asks for none)."""
    if config.safety is None or not getattr(source, "guarded", True):
        return None
    box = None
    if config.safety.workspace is None and hasattr(source, "wrist_targets"):
        box = workspace_of_targets(source.wrist_targets(), config.safety.workspace_margin)
    return GuardedMotion(rig, config.safety, 1.0 / config.hz, box)


def write_index(out: Path, results: list[CollectedEpisode]) -> None:
    """OUT/demos.json: every kept episode of OUT (this session's added to earlier ones)."""
    index_path = out / "demos.json"
    rows = []
    if index_path.exists():
        try:
            rows = json.loads(index_path.read_text()).get("episodes", [])
        except ValueError:
            rows = []
    rows += [{k: v for k, v in asdict(r).items() if k != "kept"} for r in results if r.kept]
    atomic_write_json({"source": "tacdex collect", "episodes": rows}, index_path)
