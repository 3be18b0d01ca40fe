"""Requests larger than the memory there is raise MemoryError naming the size asked for,
instead of aborting the interpreter (issue 16). Inputs are zero-stride views
(np.broadcast_to), so nothing large is allocated by the test itself, and the sizes are
chosen above this machine's memory whatever it has."""
from __future__ import annotations

import numpy as np
import pytest

import tacdex
import tacdex_core
from tacdex.pretrain.synthetic import uniform_frames


def _available_bytes() -> int:
    with open("/proc/meminfo") as f:
        info = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in f}
    return info["MemAvailable"] + info.get("SwapFree", 0)


def _frames_beyond_memory(bytes_per_frame: int, at_least: int = 10**7) -> int:
    return max(at_least, 4 * _available_bytes() // bytes_per_frame)


@pytest.fixture(scope="module")
def hand():
    return tacdex.load_hand()


def test_featurize_of_ten_million_frames_is_a_memory_error(hand):
    # ~13.6 kB of float32 outputs a frame
    n = _frames_beyond_memory(3000)
    joints = np.broadcast_to(np.zeros((1, hand.num_joints)), (n, hand.num_joints))
    raw = np.broadcast_to(np.zeros((1, hand.num_taxels, 3), np.int16), (n, hand.num_taxels, 3))
    with pytest.raises(MemoryError, match=rf"featurize of {n} frames.*bytes"):
        hand.featurize(joints, raw)
    # The interpreter is still fine, and so is a normal call.
    f = hand.featurize(np.zeros((2, hand.num_joints)), np.zeros((2, hand.num_taxels, 3), np.int16))
    assert f["canonical"].shape[0] == 2


def test_small_featurize_calls_do_not_ask_the_kernel(hand):
    # Reading /proc/meminfo costs about 10 us, more than a whole one-frame call (issue 34):
    # only requests above 64 MiB ask, and a call asks at most once for all its outputs.
    joints, raw = uniform_frames(hand, 1000)
    before = tacdex_core._memory_queries()
    for k in range(50):
        hand.featurize(joints[k], raw[k])
        hand.featurize(joints[k], raw[k], keys=["canonical"])
    hand.featurize(joints, raw)  # 13.6 MB of outputs: still small
    hand.featurize(joints, raw.astype(np.float64), rotation="rot6d", pose="taxel")
    hand.featurize(joints, raw, out=hand.featurize(joints, raw))
    assert tacdex_core._memory_queries() == before


def test_large_featurize_calls_ask_the_kernel_once(hand):
    n = 6_000  # 82 MB of outputs (13.6 kB a frame), above the 64 MiB threshold
    joints, raw = uniform_frames(hand, n)
    before = tacdex_core._memory_queries()
    out = hand.featurize(joints, raw)
    assert out["canonical"].shape[0] == n
    assert tacdex_core._memory_queries() == before + 1
    del out
    # A request beyond the memory there is: MemoryError naming it, after one query.
    n = _frames_beyond_memory(3000)
    joints = np.broadcast_to(np.zeros((1, hand.num_joints)), (n, hand.num_joints))
    raw = np.broadcast_to(np.zeros((1, hand.num_taxels, 3), np.int16), (n, hand.num_taxels, 3))
    before = tacdex_core._memory_queries()
    with pytest.raises(MemoryError, match=rf"featurize of {n} frames.*bytes"):
        hand.featurize(joints, raw, keys=["net_force", "canonical"])
    assert tacdex_core._memory_queries() == before + 1


def test_edge_index_of_a_huge_batch_is_a_memory_error(hand):
    e = hand.edge_index().shape[1]
    batch = _frames_beyond_memory(2 * e * 8)
    with pytest.raises(MemoryError, match=rf"edge_index\(batch={batch}\).*bytes"):
        hand.edge_index(batch=batch)
    assert hand.edge_index(batch=2).shape == (2, 2 * e)


def test_edge_index_size_overflow_is_a_memory_error(hand):
    with pytest.raises(MemoryError, match="64-bit"):
        hand.edge_index(batch=2**62)


def _chain_urdf(links: int) -> str:
    parts = ['<robot name="chain">'] + [f'<link name="l{i}"/>' for i in range(links)]
    for i in range(1, links):
        parts.append(f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
                     '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>')
    return "".join(parts + ["</robot>"])


def test_link_poses_on_a_huge_input_is_a_memory_error():
    robot = tacdex_core.Robot.from_urdf_string(_chain_urdf(2000))
    dof = len(robot.joint_names)
    n = _frames_beyond_memory(2000 * 128, at_least=10**5)
    q = np.broadcast_to(np.zeros((1, dof)), (n, dof))
    with pytest.raises(MemoryError, match=rf"link_poses of {n} frames x 2000 links.*bytes"):
        robot.link_poses(q)
    assert robot.link_poses(np.zeros((3, dof))).shape == (3, 2000, 4, 4)


def test_tactile_image_of_a_huge_strided_input_is_a_memory_error(hand):
    # issue 35: a strided (here zero-stride) input is copied to f64 first; numpy's failed
    # copy came out as "raw_force must be a numeric array". Now it is checked before, as
    # featurize's inputs are.
    n = _frames_beyond_memory(hand.num_taxels * 3 * 8)
    raw = np.broadcast_to(np.zeros((1, hand.num_taxels, 3), np.int16), (n, hand.num_taxels, 3))
    with pytest.raises(MemoryError, match=rf"tactile_image of {n} frames.*bytes"):
        hand.tactile_image(raw)
    assert hand.tactile_image(raw[:2]).shape == (2, 3, *hand.image_shape)


def test_a_request_of_nearly_all_the_available_memory_is_refused():
    # issue 35: link_poses of 10M frames (21.5 GiB) passed the check on a 23 GiB machine
    # (it compared with all of MemAvailable) and would have been killed while written. A
    # request keeps a margin: here 97% of what is available, sized on this machine.
    available, usable = tacdex_core._memory_figures()
    # Without the margin the request below would be attempted: check it first.
    assert usable == available - max(available // 8, 512 << 20)
    robot = tacdex_core.Robot.from_urdf_string(_chain_urdf(2000))
    dof = len(robot.joint_names)
    n = int(0.97 * available) // (2000 * 128 + dof * 8)
    q = np.broadcast_to(np.zeros((1, dof)), (n, dof))
    with pytest.raises(MemoryError, match=rf"link_poses of {n} frames x 2000 links.*GiB may be taken .*less a margin"):
        robot.link_poses(q)
