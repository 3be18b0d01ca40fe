"""`tacdex export-lerobot` on what `tacdex sim demos` writes (a directory of MCAP episodes, as
`tacdex train --data` reads it), read back with `import_lerobot`; and the simulator's
privileged state, which stays out of the dataset unless asked for."""
import json
import warnings

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from tacdex.cli import main as cli  # noqa: E402
from tacdex.data.lerobot.export import export_lerobot  # noqa: E402
from tacdex.data.lerobot.importer import import_lerobot  # noqa: E402
from tacdex.data.logs import open_data  # noqa: E402
from tacdex.data.replay_buffer import PRIVILEGED_KEY  # noqa: E402

EXACT_KEYS = ("joints", "raw_force", "arm_pose", "action")


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two `sort` demonstrations (its privileged state holds the heavy flag) and the buffer
    `tacdex train` makes of them."""
    out = tmp_path_factory.mktemp("sort") / "demos"
    assert cli(["sim", "demos", "--task", "sort", "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    trained_on = open_data(out, progress=False)
    assert trained_on.n_episodes == 2 and PRIVILEGED_KEY in trained_on.keys()
    return out, trained_on


def _features(ds) -> dict:
    return json.loads((ds / "meta" / "info.json").read_text())["features"]


def test_export_reads_the_mcap_directory_train_reads(demos, tmp_path, capsys):
    out, trained_on = demos
    ds = tmp_path / "ds"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cli(["export-lerobot", "--data", str(out), "--out", str(ds), "--task", "sort the blocks"]) == 0
    printed = capsys.readouterr().out
    assert "exported 2 episodes" in printed and "left out the simulator's privileged state" in printed, printed
    assert not [w for w in caught if "privileged" in str(w.message)]
    assert "observation.privileged" not in _features(ds)  # the answer the policy should find by touch

    back, summary = import_lerobot(ds, progress=False)
    assert summary.episodes == 2 and summary.tasks == ["sort the blocks"]
    assert list(back.episode_lengths) == list(trained_on.episode_lengths)
    assert PRIVILEGED_KEY not in back.keys()
    for k in EXACT_KEYS:
        np.testing.assert_array_equal(back[k][:], trained_on[k][:], err_msg=k)
    # the camera went through the (lossy) video encoder
    assert np.abs(back["image"][:].astype(float) - trained_on["image"][:]).mean() < 6.0


def test_privileged_state_is_exported_only_when_asked_for_and_warned_of(demos, tmp_path, capsys):
    out, trained_on = demos
    with pytest.warns(UserWarning, match="privileged state as observation.privileged"):
        s = export_lerobot(out, tmp_path / "ds", videos=False, include_privileged=True, progress=False)
    assert not s.privileged_left_out
    assert _features(tmp_path / "ds")["observation.privileged"]["shape"] == [trained_on[PRIVILEGED_KEY].shape[1]]
    back, _ = import_lerobot(tmp_path / "ds", progress=False)
    np.testing.assert_array_equal(back[PRIVILEGED_KEY][:], trained_on[PRIVILEGED_KEY][:])
    np.testing.assert_array_equal(back["image"][:], trained_on["image"][:])  # PNG: lossless

    s = export_lerobot(trained_on, tmp_path / "quiet", videos=False, progress=False)  # the default leaves it out
    assert s.privileged_left_out and "observation.privileged" not in _features(tmp_path / "quiet")

    with pytest.warns(UserWarning, match="privileged"):
        assert cli(["export-lerobot", "--data", str(out), "--out", str(tmp_path / "cli"), "--no-videos",
                    "--include-privileged"]) == 0
    assert "left out" not in capsys.readouterr().out
    assert "observation.privileged" in _features(tmp_path / "cli")
