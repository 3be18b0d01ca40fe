"""tacdex.geometry, the one home of the rotation maths: wxyz quaternions, and the same bits
as MuJoCo's own quaternion product and rotation (the simulator's tasks use these)."""
import mujoco
import numpy as np

from tacdex import geometry as g


def test_product_and_rotation_are_mujocos_to_the_bit():
    rng = np.random.default_rng(0)
    for _ in range(500):
        a, b, v = rng.normal(size=4), rng.normal(size=4), rng.normal(size=3)
        out = np.zeros(4)
        mujoco.mju_mulQuat(out, a, b)
        assert np.array_equal(g.quat_mul(a, b), out)
        u = a / np.linalg.norm(a)
        out3 = np.zeros(3)
        mujoco.mju_rotVecQuat(out3, v, u)
        assert np.array_equal(g.quat_rotate(u, v), out3)
    assert np.array_equal(g.quat_rotate([1.0, 0, 0, 0], [1.0, 2, 3]), [1.0, 2, 3])


def test_matrices_are_wxyz_and_agree_with_the_rotation():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(50, 4))
    mats = g.quat_matrices(q)
    for qi, m in zip(q, mats):
        u = qi / np.linalg.norm(qi)
        assert np.allclose(m, g.quat_to_matrix(qi), atol=1e-15)
        v = rng.normal(size=3)
        assert np.allclose(m @ v, g.quat_rotate(u, v), atol=1e-12)
        assert np.allclose(g.matrix_to_quaternion(m), g.unit_quaternion(qi), atol=1e-9)
    yaw = g.quat_yaw(np.pi / 2)  # w first: a quarter turn about z takes x to y
    assert np.allclose(yaw, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert np.allclose(g.quat_rotate(yaw, [1.0, 0, 0]), [0, 1, 0])
    assert g.quat_yaw(np.zeros(3)).shape == (3, 4)
    assert np.allclose(g.quat_mul(yaw, yaw), g.quat_axis_angle([0, 0, 2], np.pi))
