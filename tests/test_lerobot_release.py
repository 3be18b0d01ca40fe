"""The v3.0 export loaded by the released lerobot: `LeRobotDataset` on the local root, offline
(no Hub), reading frames with their tactile fields and camera image.

lerobot 0.4.4 (PyPI's current release) accepts tacdex's torch 2.9.1 but wants rerun-sdk < 0.27
(tacdex pins 0.46) and brings hardware and logging packages, so it does not go into .venv. Where
lerobot is not importable, this test builds a side environment once, cached in
~/.cache/tacdex-lerobot-<hash of the pins> (TACDEX_LEROBOT_VENV names another place): a venv that
sees .venv's packages through a .pth file (torch is not downloaded again) and adds lerobot without
its dependencies plus the few that loading a dataset imports, at the versions below (what pip
resolved for lerobot 0.4.4 on this torch). About 170 MB the first time, hence `slow`.
"""
import hashlib
import json
import os
import site
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("av")

from tacdex.data.lerobot.export import export_lerobot  # noqa: E402
from tacdex.data.replay_buffer import ReplayBuffer  # noqa: E402
from tacdex.data.synthetic import synthetic_episode  # noqa: E402

pytestmark = pytest.mark.slow

LEROBOT = "lerobot==0.4.4"  # installed --no-deps: its hardware extras and rerun pin stay out
LOADING_DEPS = ["datasets==4.8.5", "huggingface-hub==0.35.3", "accelerate==1.16.0", "torchvision==0.24.1",
                "jsonlines==4.0.0", "packaging==25.0", "pandas==3.1.2", "av==15.1.0"]

LOADER = r"""
import json, sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
import lerobot
# pyav: torchcodec needs FFmpeg's shared libraries installed on the system, PyAV ships its own
ds = LeRobotDataset("local/tacdex", root=sys.argv[1], video_backend="pyav")
out = {"version": getattr(lerobot, "__version__", None), "len": len(ds), "episodes": ds.meta.total_episodes,
       "video_keys": ds.meta.video_keys, "frames": {}}
for i in (0, 6, len(ds) - 1):
    item = ds[i]
    out["frames"][str(i)] = {
        "episode_index": int(item["episode_index"]), "frame_index": int(item["frame_index"]), "task": item["task"],
        "state": item["observation.state"].tolist(), "raw_force": item["observation.tactile.raw_force"].tolist(),
        "action": item["action"].tolist(), "image_shape": list(item["observation.image"].shape),
        "image": item["observation.image"].tolist(),
    }
out["stats_force_mean"] = ds.meta.stats["observation.tactile.raw_force"]["mean"].tolist()
print("RESULT " + json.dumps(out))
"""


def _lerobot_python() -> str:
    """An interpreter that imports lerobot: this one, or the cached side environment."""
    try:
        import lerobot.datasets.lerobot_dataset  # noqa: F401

        return sys.executable
    except ImportError:
        pass
    pins = [LEROBOT, *LOADING_DEPS]
    tag = hashlib.sha256(" ".join(pins).encode()).hexdigest()[:10]
    venv = Path(os.environ.get("TACDEX_LEROBOT_VENV") or Path.home() / ".cache" / f"tacdex-lerobot-{tag}")
    python = venv / "bin" / "python"
    ready = venv / "tacdex-ready"
    if ready.is_file() and python.exists():
        return str(python)
    try:
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True, capture_output=True)
        site_dir = Path(subprocess.run([str(python), "-c", "import site; print(site.getsitepackages()[0])"],
                                       check=True, capture_output=True, text=True).stdout.strip())
        # .venv's packages (torch, numpy, pyarrow, PIL) after the side environment's own
        (site_dir / "tacdex_base.pth").write_text(site.getsitepackages()[0] + "\n")
        pip = [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
        subprocess.run(pip + ["--no-deps", LEROBOT], check=True, capture_output=True, text=True, timeout=900)
        subprocess.run(pip + LOADING_DEPS, check=True, capture_output=True, text=True, timeout=900)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as err:
        detail = getattr(err, "stderr", "") or ""
        pytest.skip(f"could not build the lerobot environment in {venv} (no package index?): {str(detail)[-400:]}")
    ready.write_text(" ".join(pins) + "\n")
    return str(python)


def test_released_lerobot_loads_the_export(tmp_path):
    rng = np.random.default_rng(5)
    eps = [synthetic_episode(rng, n, image_size=(64, 64)) for n in (5, 8, 3)]
    ReplayBuffer.from_episodes(eps, tmp_path / "flip.zarr")
    export_lerobot(tmp_path / "flip.zarr", tmp_path / "ds", fps=10, task="flip the object", progress=False)

    python = _lerobot_python()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf")}
    run = subprocess.run([python, "-c", LOADER, str(tmp_path / "ds")], capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    got = json.loads(next(line for line in run.stdout.splitlines() if line.startswith("RESULT "))[7:])
    assert (got["len"], got["episodes"], got["video_keys"]) == (16, 3, ["observation.image"])
    cat = {k: np.concatenate([e[k] for e in eps]) for k in eps[0]}
    for i, frame in got["frames"].items():
        i = int(i)
        assert frame["task"] == "flip the object"
        assert (frame["episode_index"], frame["frame_index"]) == {0: (0, 0), 6: (1, 1), 15: (2, 2)}[i]
        np.testing.assert_array_equal(np.float32(frame["raw_force"]), cat["raw_force"][i].reshape(-1))
        np.testing.assert_array_equal(np.float32(frame["state"]), np.concatenate([cat["arm_pose"][i], cat["joints"][i]]))
        np.testing.assert_array_equal(np.float32(frame["action"]), cat["action"][i])
        assert frame["image_shape"] == [3, 64, 64]  # channels first, in [0, 1], as lerobot hands images over
        image = np.transpose(np.array(frame["image"]), (1, 2, 0)) * 255
        assert np.abs(image - cat["image"][i]).mean() < 3.0  # decoded from the MP4 at the frame's timestamp
    np.testing.assert_allclose(got["stats_force_mean"], cat["raw_force"].reshape(16, -1).mean(0), atol=1e-4)
