"""`tacdex export-lerobot` (LeRobot codebase v3.0, the default) checked without lerobot: the
files and their parquet schemas as lerobot 0.4.4's own writer lays them out, info.json, the
statistics against numpy, the MP4 decoded with PyAV; and `tacdex import-lerobot` back into a
replay buffer. Loading with the released lerobot itself: tests/test_lerobot_release.py (slow)."""
import json

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("av")

from tacdex import cli  # noqa: E402
from tacdex.data.lerobot import v30  # noqa: E402
from tacdex.data.lerobot.export import export_lerobot  # noqa: E402
from tacdex.data.lerobot.importer import import_lerobot  # noqa: E402
from tacdex.data.lerobot.video import read_frames  # noqa: E402
from tacdex.data.logs import open_data  # noqa: E402
from tacdex.data.replay_buffer import POLICY_KEYS, ReplayBuffer  # noqa: E402
from tacdex.data.synthetic import synthetic_episode  # noqa: E402

LENGTHS = (5, 8, 3)
FPS = 5
# the info.json keys lerobot 0.4.4 writes (create_empty_dataset_info, then the totals)
INFO_KEYS = {"codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
             "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path", "features"}
STAT_KEYS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}


def _episodes(image_size=(64, 64)):
    rng = np.random.default_rng(3)
    eps = []
    for n in LENGTHS:
        ep = synthetic_episode(rng, n, image_size=image_size)  # smooth frames: what a video codec keeps well
        ep["reward"] = rng.standard_normal(n).astype(np.float32)
        ep["contact"] = rng.integers(0, 2, (n, 2, 2)).astype(np.uint8)
        eps.append(ep)
    return eps


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot3")
    eps = _episodes()
    ReplayBuffer.from_episodes(eps, root / "flip.zarr")
    summary = export_lerobot(root / "flip.zarr", root / "ds", fps=FPS, robot_type="leap_paxini", progress=False)
    return eps, root / "ds", summary


def test_files_are_lerobots_layout(exported):
    _, ds, summary = exported
    files = sorted(str(p.relative_to(ds)) for p in ds.rglob("*") if p.is_file())
    assert files == ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/info.json",
                     "meta/stats.json", "meta/tasks.parquet", "videos/observation.image/chunk-000/file-000.mp4"]
    assert (summary.format, summary.episodes, summary.frames, summary.chunks, summary.videos) == ("v3.0", 3, 16, 1, 1)


def test_info_json(exported):
    _, ds, summary = exported
    info = json.loads((ds / "meta" / "info.json").read_text())
    assert set(info) == INFO_KEYS and info["features"] == summary.features
    assert (info["codebase_version"], info["robot_type"], info["fps"]) == ("v3.0", "leap_paxini", FPS)
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"], info["splits"]) == (3, 16, 1, {"train": "0:3"})
    assert (info["chunks_size"], info["data_files_size_in_mb"], info["video_files_size_in_mb"]) == (1000, 100, 200)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    assert f["observation.image"] == {
        "dtype": "video", "shape": [64, 64, 3], "names": ["height", "width", "channels"],
        "info": {"video.height": 64, "video.width": 64, "video.codec": "av1", "video.pix_fmt": "yuv420p",
                 "video.is_depth_map": False, "video.fps": FPS, "video.channels": 3, "has_audio": False}}
    assert f["observation.tactile.raw_force"]["shape"] == [360] and f["observation.tactile.raw_force"]["info"] == {"source_shape": [120, 3]}
    assert f["observation.state"]["names"][:4] == ["arm.x", "arm.y", "arm.z", "arm.qw"] and f["action"]["shape"] == [23]
    assert f["next.reward"]["dtype"] == "float32" and f["observation.contact"]["info"] == {"source_shape": [2, 2]}


def test_data_parquet(exported):
    eps, ds, _ = exported
    t = pq.read_table(ds / "data/chunk-000/file-000.parquet")
    s = t.schema
    assert "observation.image" not in s.names  # a video feature lives in the MP4 only
    assert s.field("observation.state").type == pa.list_(pa.float32(), 23)
    assert s.field("observation.tactile.raw_force").type == pa.list_(pa.float32(), 360)
    assert s.field("timestamp").type == pa.float32() and s.field("index").type == pa.int64()
    hf = json.loads(s.metadata[b"huggingface"])["info"]["features"]
    assert hf["action"] == {"feature": {"dtype": "float32", "_type": "Value"}, "length": 23, "_type": "List"}
    assert hf["frame_index"] == {"dtype": "int64", "_type": "Value"}
    d = t.to_pydict()
    assert d["index"] == list(range(16))
    assert d["episode_index"] == [0] * 5 + [1] * 8 + [2] * 3 and d["task_index"] == [0] * 16
    assert d["frame_index"] == list(range(5)) + list(range(8)) + list(range(3))
    np.testing.assert_array_equal(np.float32(d["timestamp"][5:13]), (np.arange(8) / FPS).astype(np.float32))
    cat = {k: np.concatenate([e[k] for e in eps]) for k in eps[0]}
    np.testing.assert_array_equal(np.float32(d["observation.state"]), np.concatenate([cat["arm_pose"], cat["joints"]], 1))
    np.testing.assert_array_equal(np.float32(d["observation.tactile.raw_force"]), cat["raw_force"].reshape(16, 360))
    np.testing.assert_array_equal(np.float32(d["next.reward"]), cat["reward"])


def test_episodes_parquet(exported):
    eps, ds, _ = exported
    t = pq.read_table(ds / "meta/episodes/chunk-000/file-000.parquet")
    assert t.schema.field("tasks").type == pa.list_(pa.string())
    assert t.schema.field("videos/observation.image/from_timestamp").type == pa.float64()
    rows = t.to_pylist()
    starts = np.cumsum([0, *LENGTHS])
    for i, (row, n) in enumerate(zip(rows, LENGTHS)):
        assert (row["episode_index"], row["tasks"], row["length"]) == (i, ["flip"], n)
        assert (row["data/chunk_index"], row["data/file_index"], row["meta/episodes/chunk_index"]) == (0, 0, 0)
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (starts[i], starts[i + 1])
        assert row["videos/observation.image/from_timestamp"] == pytest.approx(starts[i] / FPS)
        assert row["videos/observation.image/to_timestamp"] == pytest.approx(starts[i + 1] / FPS)
        state = np.concatenate([eps[i]["arm_pose"], eps[i]["joints"]], 1).astype(np.float64)
        np.testing.assert_allclose(row["stats/observation.state/mean"], state.mean(0), rtol=1e-9)
        np.testing.assert_allclose(row["stats/observation.state/q50"], np.quantile(state, 0.5, axis=0), rtol=1e-6)
        assert row["stats/observation.state/count"] == [n]
        assert np.array(row["stats/observation.image/mean"]).shape == (3, 1, 1)
    names = {c.split("/")[2] for c in t.column_names if c.startswith("stats/observation.state/")}
    assert names == STAT_KEYS


def test_tasks_parquet_reads_as_lerobots_dataframe(exported):
    _, ds, _ = exported
    t = pq.read_table(ds / "meta/tasks.parquet")
    assert t.to_pydict() == {"task_index": [0], "__index_level_0__": ["flip"]}
    # what pandas.read_parquet turns into the task-text index lerobot looks tasks up in
    assert json.loads(t.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]


def test_dataset_stats(exported):
    eps, ds, _ = exported
    stats = json.loads((ds / "meta" / "stats.json").read_text())
    cat = {k: np.concatenate([e[k] for e in eps]) for k in eps[0]}
    force = cat["raw_force"].reshape(16, -1).astype(np.float64)
    s = stats["observation.tactile.raw_force"]
    assert set(s) == STAT_KEYS and s["count"] == [16]
    np.testing.assert_allclose(s["mean"], force.mean(0), atol=1e-9)
    np.testing.assert_allclose(s["std"], force.std(0), atol=1e-9)
    np.testing.assert_allclose(s["q90"], np.quantile(force, 0.9, axis=0), atol=1e-9)
    img = stats["observation.image"]
    np.testing.assert_allclose(np.ravel(img["mean"]), (cat["image"] / 255.0).mean((0, 1, 2)), atol=1e-12)
    np.testing.assert_allclose(np.ravel(img["max"]), cat["image"].max((0, 1, 2)) / 255.0)
    assert stats["index"]["max"] == [15] and stats["timestamp"]["min"] == [0.0]


def test_video_decodes_to_the_frames(exported):
    eps, ds, _ = exported
    decoded = list(read_frames(ds / "videos/observation.image/chunk-000/file-000.mp4"))
    assert len(decoded) == 16
    np.testing.assert_allclose([t for t, _ in decoded], np.arange(16) / FPS, atol=1e-6)
    frames = np.stack([f for _, f in decoded]).astype(float)
    original = np.concatenate([e["image"] for e in eps]).astype(float)
    assert frames.shape == original.shape
    assert np.abs(frames - original).mean() < 3.0  # AV1 at LeRobot's CRF 30: lossy, but close


def test_pngs_in_the_parquet_without_videos(tmp_path):
    eps = _episodes(image_size=(12, 15))  # odd width: fine for PNG
    s = export_lerobot(ReplayBuffer.from_episodes(eps), tmp_path / "ds", progress=False, videos=False)
    assert s.videos == 0 and not (tmp_path / "ds" / "videos").exists()
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert info["video_path"] is None and info["features"]["observation.image"]["dtype"] == "image"
    buf, _ = import_lerobot(tmp_path / "ds", progress=False)
    np.testing.assert_array_equal(buf["image"][:], np.concatenate([e["image"] for e in eps]))  # PNG: lossless
    with pytest.raises(ValueError, match="even height and width"):
        export_lerobot(ReplayBuffer.from_episodes(eps), tmp_path / "odd", progress=False)
    assert not (tmp_path / "odd").exists()


def test_episodes_split_over_files(tmp_path, monkeypatch):
    eps = _episodes(image_size=(16, 16))  # under 64 px: H.264 (SVT-AV1 crashes on frames this small)
    monkeypatch.setattr(v30, "DATA_FILE_SIZE_MB", 5 * 1800 / 2**20)  # about 5 frames a file
    export_lerobot(ReplayBuffer.from_episodes(eps), tmp_path / "ds", progress=False)
    rows = pq.read_table(tmp_path / "ds/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["data/file_index"] for r in rows] == [0, 1, 2]
    assert [r["videos/observation.image/from_timestamp"] for r in rows] == [0.0, 0.0, 0.0]
    assert len(list((tmp_path / "ds" / "videos").rglob("*.mp4"))) == 3
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["features"]["observation.image"]["info"]["video.codec"] == "h264"
    buf, summary = import_lerobot(tmp_path / "ds", progress=False)
    assert summary.episodes == 3 and list(buf.episode_lengths) == list(LENGTHS)


def test_import_gives_a_training_buffer(exported, tmp_path):
    eps, ds, _ = exported
    _, summary = import_lerobot(ds, tmp_path / "back.zarr", progress=False)
    assert summary.out == tmp_path / "back.zarr" and summary.tasks == ["flip"] and summary.fps == FPS
    buf = open_data(tmp_path / "back.zarr")  # what `tacdex train --data` opens
    assert set(POLICY_KEYS) <= set(buf.keys()) and {"reward", "contact"} <= set(buf.keys())
    assert list(buf.episode_lengths) == list(LENGTHS)
    for i, ep in enumerate(eps):
        got = buf.get_episode(i)
        for k in ("joints", "arm_pose", "action", "raw_force", "reward"):
            assert got[k].shape == ep[k].shape and got[k].dtype == np.float32
            np.testing.assert_array_equal(got[k], ep[k])
        np.testing.assert_array_equal(got["contact"], ep["contact"])
        assert got["image"].dtype == np.uint8 and np.abs(got["image"].astype(float) - ep["image"]).mean() < 3.0
    with pytest.raises(FileExistsError, match="overwrite"):
        import_lerobot(ds, tmp_path / "back.zarr", progress=False)
    import_lerobot(ds, tmp_path / "back.zarr", overwrite=True, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["back.zarr"]


def test_import_refusals(exported, tmp_path):
    eps, ds, _ = exported
    with pytest.raises(FileNotFoundError, match="not a LeRobot dataset"):
        import_lerobot(tmp_path, progress=False)
    export_lerobot(ReplayBuffer.from_episodes(eps), tmp_path / "v21", format="v2.1", progress=False)
    with pytest.raises(ValueError, match="v2.1 dataset; this reads v3.0"):
        import_lerobot(tmp_path / "v21", progress=False)
    (tmp_path / "x").mkdir()
    notes = tmp_path / "x" / "keep.txt"
    notes.write_text("mine")
    with pytest.raises(ValueError, match="not a replay buffer"):
        import_lerobot(ds, tmp_path / "x", overwrite=True, progress=False)
    assert notes.read_text() == "mine"


def test_import_needs_the_tactile_field(exported, tmp_path):
    _, ds, _ = exported
    info = json.loads((ds / "meta" / "info.json").read_text())
    del info["features"]["observation.tactile.raw_force"]
    from tacdex.data.lerobot.importer import plan_fields

    with pytest.raises(ValueError, match=r"no field for the buffer keys \['raw_force'\]"):
        plan_fields(info["features"])


def test_cli_round_trip(exported, tmp_path, capsys):
    _, ds, _ = exported
    assert cli.main(["import-lerobot", "--data", str(ds), "--out", str(tmp_path / "b.zarr")]) == 0
    assert "imported 3 episodes (16 frames" in capsys.readouterr().out
    assert cli.main(["import-lerobot", "--data", str(tmp_path), "--out", str(tmp_path / "c.zarr")]) == 2
    err = capsys.readouterr().err
    assert "not a LeRobot dataset" in err and "Traceback" not in err
    argv = ["export-lerobot", "--data", str(tmp_path / "b.zarr"), "--out", str(tmp_path / "ds2"), "--no-videos"]
    assert cli.main(argv) == 0 and "(0 video files)" in capsys.readouterr().out
