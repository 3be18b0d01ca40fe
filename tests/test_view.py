"""`tacdex view`: three kinds of log (the real recorder through the emulator, a sim play
episode with a camera, a bench rollout trace with predicted action chunks) logged into rerun
offscreen, the .rrd read back, and what it holds checked against the log and the hand."""
from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

import tacdex  # noqa: E402
from tacdex import cli  # noqa: E402
from tacdex.io import read_episode  # noqa: E402
from tacdex.pretrain.synthetic import uniform_frames  # noqa: E402
from test_driver_pty import HAND, record_until_emulators_done, start_emulator  # noqa: E402

HAND_OBJ = tacdex.load_hand()


def read_rrd(path: Path) -> dict:
    """entity path -> {"static": merged static columns, "rows": [temporal rows as dicts]}."""
    readers = RrdReader(path)
    assert len(readers.blueprints()) == 1, "the .rrd carries its layout"
    out: dict = collections.defaultdict(lambda: {"static": {}, "rows": []})
    for chunk in readers.stream():
        rb = chunk.to_record_batch()
        batch = {name: (col.cast("int64") if str(col.type).startswith("timestamp") else col).to_pylist()
                 for name, col in zip(rb.schema.names, rb.columns)}
        e = out[chunk.entity_path]
        if chunk.is_static:
            e["static"].update({k: v[0] for k, v in batch.items() if ":" in k})
        else:
            e["rows"] += [{k: batch[k][i] for k in batch} for i in range(chunk.num_rows)]
    for e in out.values():
        e["rows"].sort(key=lambda r: r["frame"])
    return dict(out)


def frames(entity: dict) -> list[int]:
    return [r["frame"] for r in entity["rows"]]


def view(log, tmp_path: Path, name: str, *extra) -> dict:
    rrd = tmp_path / f"{name}.rrd"
    assert cli.main(["view", str(log), "--save", str(rrd), *extra]) == 0
    return read_rrd(rrd)


def check_hand(rrd: dict, n: int) -> None:
    """What every log gives: the hand at each of its n frames, every taxel and force."""
    hand = HAND_OBJ
    for link in hand.robot.link_names:
        assert frames(rrd[f"/world/hand/links/{link}"]) == list(range(n)), link
    boxes = [e for p, e in rrd.items() if "/visual_" in p and "Boxes3D:half_sizes" in e["static"]]
    assert len(boxes) == len(hand.robot.link_visuals) == 19  # every URDF <visual> of the shipped hand is a box
    for entity, per_frame in (("taxels", hand.num_taxels), ("shear", hand.num_taxels),
                              ("sensor_force", hand.num_sensors), ("net_force", 1)):
        e = rrd[f"/world/hand/{entity}"]
        assert frames(e) == list(range(n)), entity
        positions = "Points3D:positions" if entity == "taxels" else "Arrows3D:vectors"
        assert {len(r[positions]) for r in e["rows"]} == {per_frame}, entity
    assert frames(rrd["/plots/net_force"]) == list(range(n))
    assert {len(r["Scalars:scalars"]) for r in rrd["/plots/sensor_force"]["rows"]} == {hand.num_sensors}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Both ports of the hand through `tacdex-log emulate` + `tacdex-log record`: tactile only."""
    tmp = tmp_path_factory.mktemp("recorded")
    links = [tmp / "pax0", tmp / "pax1"]
    ems = [start_emulator(links[0], 200, 500, seed=1), start_emulator(links[1], 200, 500, seed=2)]
    out = tmp / "rec.mcap"
    record_until_emulators_done(HAND, ems, links, out)
    return out


def test_recorded_log(recorded, tmp_path):
    ep = read_episode(recorded, hand=HAND_OBJ)
    assert len(ep) > 10 and ep.joints.shape[1] == 0
    rrd = view(recorded, tmp_path, "rec")
    check_hand(rrd, len(ep))
    assert not any(p.startswith("/camera") for p in rrd)  # the log has no image
    assert "/plots/joints" not in rrd and "/plots/actions" not in rrd
    assert f"{len(ep)} frames without joints, drawn at 0" in rrd["/info"]["static"]["TextDocument:text"][0]
    # the emulator's counts, coloured: the taxel pressed hardest gets the top of the colour map
    z = ep.forces[..., 2].astype(float)
    i, t = np.unravel_index(np.argmax(z), z.shape)
    assert rrd["/world/hand/taxels"]["rows"][i]["Points3D:colors"][t] == 0x8C003CFF


@pytest.fixture(scope="module")
def play_dir(tmp_path_factory):
    from tacdex.sim.play import PlayConfig, generate

    cfg = PlayConfig(steps=8, camera=True)
    cfg.sim.width, cfg.sim.height = 32, 24
    out = tmp_path_factory.mktemp("play")
    generate(out, 2, cfg=cfg, progress=False)
    return out


def test_sim_play_log(play_dir, tmp_path):
    ep = read_episode(play_dir / "episode_0001.mcap")
    n = len(ep)
    assert n == 8
    rrd = view(play_dir, tmp_path, "play", "--episode", "1")
    check_hand(rrd, n)
    assert frames(rrd["/camera/diagonal"]) == list(range(n))  # an image at every frame
    assert frames(rrd["/plots/joints"]) == list(range(n))
    assert {len(r["Scalars:scalars"]) for r in rrd["/plots/joints"]["rows"]} == {HAND_OBJ.num_joints}
    np.testing.assert_allclose([r["Scalars:scalars"] for r in rrd["/plots/actions"]["rows"]], ep.actions, rtol=1e-6)
    assert "/world/action_chunk" not in rrd  # play data has no policy


def test_hand_links_follow_the_hands_fk():
    """The links drawn carry the sensors exactly where featurize puts them: the driver-order
    joints reach the URDF's joints by name (index and middle swap their first two)."""
    from tacdex.view.scene import hand_frames

    hand = HAND_OBJ
    q, forces = uniform_frames(hand, 4, counts=(0, 60))
    f = hand_frames(hand, list(hand.joint_names), q, forces)
    pose = hand.featurize(q, forces, keys=["sensor_pose"])["sensor_pose"]
    links = list(hand.robot.link_names)
    for s, link in enumerate(hand.sensor_links):
        np.testing.assert_allclose(f.link_poses[:, links.index(link)] @ hand.sensor_offsets[s], pose[:, s], atol=1e-5)
    np.testing.assert_allclose(f.net_force, f.sensor_force.sum(axis=1))
    # per-taxel normal + shear, summed per sensor, are the sensor's force
    for s, (first, count) in enumerate(hand.sensor_taxels):
        normal_dir = f.sensor_force[:, s] - f.shear[:, first:first + count].sum(axis=1)
        assert np.allclose(np.linalg.norm(normal_dir, axis=1), f.normal[:, first:first + count].sum(axis=1), atol=1e-6)


class ChunkPolicy:
    """A policy acting in chunks, `chunk(obs)` (steps, action dim) sampled on the observation
    where the last one ran out: what a trace logs, without a trained model."""

    use_image = False

    def __init__(self, chunk):
        self.chunk = chunk

    def reset(self, seed=None):
        self.queue = collections.deque()

    def predict_chunk(self, obs):
        return self.chunk(obs)

    def act(self, obs):
        if not self.queue:
            self.queue.extend(self.predict_chunk(obs))
        return self.queue.popleft()

    def range_report(self):
        return {}


def test_bench_rollout_trace(tmp_path):
    from tacdex.bench.rollout import make_env
    from tacdex.bench.trace import trace_rollout

    env = make_env("flip", None, 7)
    try:
        policy = ChunkPolicy(lambda obs: np.stack([env.current_action()] * 3))
        outcome = trace_rollout(env, policy, 3, tmp_path / "trace.mcap", hold=10, metadata={"policy": "chunks of 3"})
    finally:
        env.sim.close()
    assert outcome["steps_logged"] == outcome["steps"] == 7 and outcome["chunks_logged"] == 3
    ep = read_episode(tmp_path / "trace.mcap")
    assert ep.metadata["rollout"]["steps"] == "7" and ep.metadata["episode"]["source"] == "tacdex.bench rollout"
    rrd = view(tmp_path / "trace.mcap", tmp_path, "trace")
    check_hand(rrd, 7)
    assert frames(rrd["/camera/diagonal"]) == list(range(7))
    assert frames(rrd["/world/hand"]) == list(range(7))  # the measured wrist pose places the hand
    assert frames(rrd["/world/action_chunk"]) == [0, 3, 6]
    # chunk k: its predicted actions on the frames it was sampled for (the last one cut at the end)
    for k, at in enumerate([0, 3, 6]):
        rows = rrd[f"/plots/action_chunk/{k}"]["rows"]
        assert frames(rrd[f"/plots/action_chunk/{k}"]) == list(range(at, min(at + 3, 7)))
        np.testing.assert_allclose(rows[0]["Scalars:scalars"], ep.actions[at], rtol=1e-6)


def test_no_display_writes_the_rrd_here_not_beside_the_log(recorded, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    data, here = tmp_path / "data", tmp_path / "here"
    data.mkdir()
    here.mkdir()
    log = data / "rec.mcap"
    log.write_bytes(recorded.read_bytes())
    monkeypatch.chdir(here)
    assert cli.main(["view", str(log), "--spawn"]) == 0
    assert "no display" in capsys.readouterr().err
    assert (here / "rec.rrd").stat().st_size > 0
    # a directory of logs: named after both, and nothing is written into the data
    assert cli.main(["view", str(data)]) == 0
    assert (here / "data_rec.rrd").stat().st_size > 0
    assert sorted(p.name for p in data.iterdir()) == ["rec.mcap"]


def failing_viewer(tmp_path: Path) -> Path:
    """A stand-in for the rerun binary that fails as rerun does where DISPLAY names no X server."""
    fake = tmp_path / "fake_rerun"
    fake.write_text("#!/bin/sh\necho 'INFO starting' >&2\n"
                    "echo 'Error: winit EventLoopError: os error: Failed to open connection to X server' >&2\nexit 1\n")
    fake.chmod(0o755)
    return fake


def test_a_viewer_that_cannot_start_is_a_one_line_error(recorded, tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setenv("RERUN_CLI_PATH", str(failing_viewer(tmp_path)))
    monkeypatch.chdir(tmp_path)
    assert cli.main(["view", str(recorded), "--spawn"]) == 2
    err = capfd.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert "the rerun viewer exited as it started" in err and "Failed to open connection to X server" in err
    assert "the recording is in rec.rrd" in err and (tmp_path / "rec.rrd").stat().st_size > 0


def test_a_live_viewer_that_cannot_start_writes_the_rrd_and_fails(tmp_path, monkeypatch, capfd):
    """bare --view where the viewer cannot start: one line, the stream in LOG.rrd (the
    documented no-display fallback), and a non-zero exit after the capture."""
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setenv("RERUN_CLI_PATH", str(failing_viewer(tmp_path)))
    out = tmp_path / "play"
    code = cli.main(["sim", "play", "--episodes", "1", "--steps", "6", "--no-progress", "--out", str(out), "--view"])
    err = capfd.readouterr().err  # the follower is a child process: its stderr is the fd's
    assert code == 1
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and errors[0].startswith("--view: error: the rerun viewer exited as it started")
    assert f"writing the live stream to {out}.rrd instead" in errors[0]
    check_hand(read_rrd(tmp_path / "play.rrd"), 6)
    assert len(read_episode(out / "episode_0000.mcap")) == 6  # the capture itself is whole


def test_screenshot_without_a_vulkan_driver_is_a_one_line_error(play_dir, tmp_path, monkeypatch, capfd):
    for name in ("VK_DRIVER_FILES", "VK_ICD_FILENAMES"):
        monkeypatch.setenv(name, str(tmp_path / "no_such_icd.json"))
    code = cli.main(["view", str(play_dir), "--save", str(tmp_path / "p.rrd"), "--screenshot", str(tmp_path / "s.png")])
    err = capfd.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert err.startswith("tacdex: error: --screenshot: no Vulkan driver") and "mesa-vulkan-drivers" in err


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert cli.main(["view"]) == 2
    assert "needs a LOG" in capsys.readouterr().err
    assert cli.main(["view", str(tmp_path)]) == 2
    assert "no .mcap logs" in capsys.readouterr().err
    assert cli.main(["view", "--rollout", "p.pt"]) == 2
    assert "--task" in capsys.readouterr().err


@pytest.mark.slow
def test_headless_screenshot(play_dir, tmp_path):
    """The viewer renders offscreen (a Vulkan adapter: a GPU, or Mesa's lavapipe on a CPU)."""
    from PIL import Image

    from tacdex.view.recording import vulkan_missing

    if vulkan_missing():
        pytest.skip("no Vulkan driver (apt-get install mesa-vulkan-drivers gives lavapipe)")
    png = tmp_path / "shot.png"
    assert cli.main(["view", str(play_dir), "--save", str(tmp_path / "p.rrd"), "--screenshot", str(png), "--frame", "4"]) == 0
    image = np.asarray(Image.open(png).convert("RGB"))
    assert image.shape == (900, 1600, 3) and image.std() > 5  # a drawn window, not a blank one


def test_cli_rollout_writes_the_trace_and_views_it(tmp_path, monkeypatch, capsys):
    import tacdex.bench.rollout as bench_rollout

    loaded = []
    def hold(obs):  # the measured pose, twice
        return np.stack([np.concatenate([obs["arm_pose"], obs["joints"]])] * 2)

    monkeypatch.setattr(bench_rollout, "load_policy", lambda job: loaded.append(job) or ChunkPolicy(hold))
    rrd = tmp_path / "flip.rrd"
    assert cli.main(["view", "--rollout", "policy.pt", "--task", "flip", "--seed", "5", "--step-limit", "4",
                     "--save", str(rrd)]) == 0
    assert loaded[0].policy == "policy.pt" and loaded[0].task == "flip"  # the bench's loader, given the policy
    ep = read_episode(tmp_path / "flip.mcap")
    assert len(ep) == 4 and ep.metadata["episode"]["policy"] == "policy.pt"
    got = read_rrd(rrd)
    check_hand(got, 4)
    assert frames(got["/world/action_chunk"]) == [0, 2]


def test_another_hand_written_by_the_recorder(tmp_path):
    """The Rust Recorder's own log of the tiny test hand (3 sensors of 4/6/9 taxels, 3 joints,
    a URDF without <visual>s), with a camera: sized and drawn from its description alone."""
    import tacdex_core

    path = Path(__file__).parent / "data" / "hands" / "tiny.toml"
    hand = tacdex.load_hand(path)
    log, n = tmp_path / "tiny.mcap", 5
    rng = np.random.default_rng(1)
    with tacdex_core.Recorder(str(log), sensor_names=hand.sensor_names, sensor_taxels=hand.taxels_per_sensor) as rec:
        for k in range(n):
            t = 1_700_000_000_000_000_000 + k * 10_000_000
            rec.write_joints(hand.joint_names, [0.1 * k] * hand.num_joints, t_ns=t)
            rec.write_tactile(None, rng.integers(0, 100, size=(hand.num_taxels, 3)).astype(np.int16), t_ns=t)
            rec.write_image("wrist", rng.integers(0, 255, size=(8, 12, 3)).astype(np.uint8), t_ns=t)
    rrd = view(log, tmp_path, "tiny", "--hand", str(path))
    assert {len(r["Points3D:positions"]) for r in rrd["/world/hand/taxels"]["rows"]} == {hand.num_taxels} == {19}
    assert {len(r["Arrows3D:vectors"]) for r in rrd["/world/hand/sensor_force"]["rows"]} == {3}
    assert not any("/visual_" in p for p in rrd)
    links = hand.robot.link_names
    assert {len(r["LineStrips3D:strips"]) for r in rrd["/world/hand/skeleton"]["rows"]} == {len(links) - 1}
    assert frames(rrd["/camera/wrist"]) == list(range(n))
    assert frames(rrd["/plots/joints"]) == list(range(n))
