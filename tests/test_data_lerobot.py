"""`tacdex export-lerobot --format v2.1`: a replay buffer written as a LeRobot v2.1 dataset and
read back with pyarrow alone (values, images, indices, meta files, stats), plus the refusals that
both formats share. v3.0 (the default): tests/test_data_lerobot_v30.py."""
import io
import json

import numpy as np
import pytest
import torch

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from tacdex import cli  # noqa: E402
from tacdex.data.lerobot import v21  # noqa: E402
from tacdex.data.lerobot.export import export_lerobot  # noqa: E402
from tacdex.data.replay_buffer import ReplayBuffer  # noqa: E402
from tacdex.data.synthetic import synthetic_episode  # noqa: E402

torch.set_num_threads(1)
LENGTHS = (5, 8, 3)


def _episodes():
    rng = np.random.default_rng(3)
    eps = []
    for n in LENGTHS:
        ep = synthetic_episode(rng, n, image_size=(12, 16))
        ep["image"] = rng.integers(0, 256, ep["image"].shape, dtype=np.uint8)  # noise: every byte value matters
        ep["reward"] = rng.standard_normal(n).astype(np.float32)  # extra keys go along too
        ep["contact"] = rng.integers(0, 2, (n, 2, 2)).astype(np.uint8)
        eps.append(ep)
    return eps


def _decode_png(data: bytes) -> np.ndarray:
    from PIL import Image

    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    eps = _episodes()
    ReplayBuffer.from_episodes(eps, root / "flip.zarr")
    summary = export_lerobot(root / "flip.zarr", root / "ds", fps=5, robot_type="leap_paxini", progress=False,
                             format="v2.1")
    return eps, root, summary


def _table(ds, i):
    return pq.read_table(ds / v21.V21_DATA_PATH.format(episode_chunk=0, episode_index=i))


def test_parquet_values_match_the_buffer(exported):
    eps, root, summary = exported
    ds = root / "ds"
    assert summary.out == ds and summary.episodes == 3 and summary.frames == sum(LENGTHS) and summary.chunks == 1
    assert summary.format == "v2.1" and summary.videos == 0
    assert not (root / "ds.partial").exists()
    start = 0
    for i, ep in enumerate(eps):
        t = _table(ds, i).to_pydict()
        n = LENGTHS[i]
        assert len(t["frame_index"]) == n
        assert t["frame_index"] == list(range(n))
        assert t["index"] == list(range(start, start + n))  # global, continuous across episodes
        assert t["episode_index"] == [i] * n and t["task_index"] == [0] * n
        np.testing.assert_array_equal(np.float32(t["timestamp"]), (np.arange(n) / 5).astype(np.float32))
        np.testing.assert_array_equal(np.float32(t["observation.state"]), np.concatenate([ep["arm_pose"], ep["joints"]], 1))
        np.testing.assert_array_equal(np.float32(t["action"]), ep["action"])
        np.testing.assert_array_equal(np.float32(t["observation.tactile.raw_force"]), ep["raw_force"].reshape(n, 360))
        np.testing.assert_array_equal(np.float32(t["next.reward"]).ravel(), ep["reward"])
        np.testing.assert_array_equal(np.int64(t["observation.contact"]), ep["contact"].reshape(n, 4))
        for k, cell in enumerate(t["observation.image"]):
            assert cell["path"] is None
            np.testing.assert_array_equal(_decode_png(cell["bytes"]), ep["image"][k])
        start += n


def test_parquet_schema_is_what_datasets_reads(exported):
    _, root, _ = exported
    schema = _table(root / "ds", 0).schema
    assert schema.field("observation.image").type == pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    assert schema.field("observation.state").type == pa.list_(pa.float32(), 23)
    assert schema.field("timestamp").type == pa.float32() and schema.field("index").type == pa.int64()
    hf = json.loads(schema.metadata[b"huggingface"])["info"]["features"]
    assert hf["observation.image"] == {"_type": "Image"}
    assert hf["action"] == {"feature": {"dtype": "float32", "_type": "Value"}, "length": 23, "_type": "Sequence"}
    assert hf["frame_index"] == {"dtype": "int64", "_type": "Value"}


def test_meta_files(exported):
    _, root, summary = exported
    meta = root / "ds" / "meta"
    info = json.loads((meta / "info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["robot_type"] == "leap_paxini"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, sum(LENGTHS), 1)
    assert (info["total_videos"], info["total_chunks"], info["chunks_size"], info["fps"]) == (0, 1, 1000, 5)
    assert info["splits"] == {"train": "0:3"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    f = info["features"]
    assert f == summary.features
    assert f["observation.image"] == {"dtype": "image", "shape": [12, 16, 3], "names": ["height", "width", "channel"]}
    assert f["observation.state"]["shape"] == [23] and len(f["observation.state"]["names"]) == 23
    assert f["observation.state"]["names"][:4] == ["arm.x", "arm.y", "arm.z", "arm.qw"]
    assert f["action"]["names"] == f["observation.state"]["names"]
    raw = f["observation.tactile.raw_force"]
    assert raw["shape"] == [360] and raw["info"] == {"source_shape": [120, 3]} and raw["names"][:2] == ["taxel_000.x", "taxel_000.y"]
    assert f["observation.contact"] == {"dtype": "int64", "shape": [4], "names": None, "info": {"source_shape": [2, 2]}}
    for c in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[c]["shape"] == [1]
    rows = [json.loads(line) for line in (meta / "episodes.jsonl").read_text().splitlines()]
    assert rows == [{"episode_index": i, "tasks": ["flip"], "length": n} for i, n in enumerate(LENGTHS)]
    assert [json.loads(line) for line in (meta / "tasks.jsonl").read_text().splitlines()] == [{"task_index": 0, "task": "flip"}]


def test_episode_stats_match_numpy(exported):
    eps, root, _ = exported
    rows = [json.loads(line) for line in (root / "ds" / "meta" / "episodes_stats.jsonl").read_text().splitlines()]
    assert [r["episode_index"] for r in rows] == [0, 1, 2]
    for ep, row in zip(eps, rows):
        s = row["stats"]
        state = np.concatenate([ep["arm_pose"], ep["joints"]], 1)
        for name, v in (("observation.state", state), ("action", ep["action"]),
                        ("observation.tactile.raw_force", ep["raw_force"].reshape(len(state), -1))):
            np.testing.assert_allclose(s[name]["min"], v.min(0))
            np.testing.assert_allclose(s[name]["max"], v.max(0))
            np.testing.assert_allclose(s[name]["mean"], v.astype(np.float64).mean(0), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(s[name]["std"], v.astype(np.float64).std(0), rtol=1e-9, atol=1e-9)
            assert s[name]["count"] == [len(v)]
        im = ep["image"].astype(np.float64) / 255.0
        img = s["observation.image"]
        assert np.array(img["mean"]).shape == (3, 1, 1) and img["count"] == [len(im)]
        np.testing.assert_allclose(np.array(img["mean"]).ravel(), im.mean((0, 1, 2)), atol=1e-12)
        np.testing.assert_allclose(np.array(img["std"]).ravel(), im.std((0, 1, 2)), atol=1e-9)
        np.testing.assert_allclose(np.array(img["min"]).ravel(), im.min((0, 1, 2)))
        np.testing.assert_allclose(np.array(img["max"]).ravel(), im.max((0, 1, 2)))
        assert s["frame_index"]["max"] == [len(im) - 1] and s["timestamp"]["min"] == [0.0]


def test_existing_dir_refused_then_overwritten(exported, tmp_path):
    _, root, _ = exported
    buf, ds = root / "flip.zarr", tmp_path / "ds"
    export_lerobot(buf, ds, progress=False)
    with pytest.raises(FileExistsError, match="overwrite"):
        export_lerobot(buf, ds, progress=False)
    s = export_lerobot(buf, ds, task="flip it", overwrite=True, progress=False, format="v2.1")
    assert s.task == "flip it" and "flip it" in (ds / "meta" / "tasks.jsonl").read_text()
    s = export_lerobot(buf, ds, overwrite=True, progress=False)  # a v3.0 export replaces a v2.1 one
    assert s.format == "v3.0" and (ds / "meta" / "tasks.parquet").is_file() and not (ds / "meta" / "tasks.jsonl").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no .partial or .replaced left
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a LeRobot dataset"):
        export_lerobot(buf, other, overwrite=True, progress=False)
    assert (other / "keep.txt").read_text() == "mine"


def test_interrupted_export_leaves_nothing_complete(exported, tmp_path, monkeypatch):
    _, root, _ = exported
    (tmp_path / "ds.partial").mkdir()  # a stale one from a killed run is replaced
    real, calls = v21._write_parquet, []

    def failing(path, *a):
        calls.append(path)
        if len(calls) == 2:
            raise OSError("disk full")
        real(path, *a)

    monkeypatch.setattr(v21, "_write_parquet", failing)
    with pytest.raises(OSError, match="disk full"):
        export_lerobot(root / "flip.zarr", tmp_path / "ds", progress=False, format="v2.1")
    assert list(tmp_path.iterdir()) == []


def test_chunks_of_episodes_from_a_buffer_in_memory(exported, tmp_path, monkeypatch):
    eps, _, _ = exported
    monkeypatch.setattr(v21, "CHUNK_SIZE", 2)
    s = export_lerobot(ReplayBuffer.from_episodes(eps), tmp_path / "ds", progress=False, format="v2.1")
    assert s.chunks == 2 and s.task == "tacdex demonstration"
    files = sorted(str(p.relative_to(tmp_path / "ds")) for p in (tmp_path / "ds" / "data").rglob("*.parquet"))
    assert files == ["data/chunk-000/episode_000000.parquet", "data/chunk-000/episode_000001.parquet",
                     "data/chunk-001/episode_000002.parquet"]
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert (info["total_chunks"], info["chunks_size"]) == (2, 2)


def test_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a replay buffer"):
        export_lerobot(tmp_path / "missing.zarr", tmp_path / "out", progress=False)
    ReplayBuffer.create(tmp_path / "empty.zarr")
    with pytest.raises(ValueError, match="empty"):
        export_lerobot(tmp_path / "empty.zarr", tmp_path / "out", progress=False)
    ep = _episodes()[0]
    del ep["raw_force"]
    ReplayBuffer.from_episodes([ep], tmp_path / "partial.zarr")
    with pytest.raises(ValueError, match=r"lacks the keys \['raw_force'\]"):
        export_lerobot(tmp_path / "partial.zarr", tmp_path / "out", progress=False)
    with pytest.raises(ValueError, match="fps"):
        export_lerobot(tmp_path / "partial.zarr", tmp_path / "out", fps=0, progress=False)
    with pytest.raises(ValueError, match="codebase versions"):
        export_lerobot(tmp_path / "partial.zarr", tmp_path / "out", format="v2.0", progress=False)
    with pytest.raises(ValueError, match="v3.0 only"):
        export_lerobot(tmp_path / "partial.zarr", tmp_path / "out", format="v2.1", videos=True, progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.partial").exists()


def test_cli(exported, tmp_path, capsys):
    _, root, _ = exported
    (tmp_path / "plain").mkdir()
    assert cli.main(["export-lerobot", "--data", str(tmp_path / "plain"), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    # an empty directory is read as train reads it: a directory of MCAP episodes, with none
    assert "tacdex: error:" in err and "no .mcap episodes under" in err and "Traceback" not in err
    argv = ["export-lerobot", "--data", str(root / "flip.zarr"), "--out", str(tmp_path / "ds"), "--fps", "20",
            "--task", "flip the cube", "--robot-type", "leap"]
    assert cli.main(argv) == 0
    assert "exported 3 episodes" in capsys.readouterr().out
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert (info["fps"], info["robot_type"]) == (20, "leap")
    assert cli.main(argv) == 2 and "--overwrite" in capsys.readouterr().err
    assert cli.main(argv + ["--overwrite"]) == 0
    assert cli.main(argv + ["--overwrite", "--format", "v2.1"]) == 0
    assert "LeRobot v2.1 dataset" in capsys.readouterr().out
    assert json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())["codebase_version"] == "v2.1"
