"""Forward kinematics against pinocchio: the public reference URDF (arm + hand) and
small URDFs of other kinds (branching legs, prismatic and continuous joints)."""
import numpy as np
import pytest

import tacdex_core

pin = pytest.importorskip("pinocchio")


def pinocchio_link_poses(urdf_text, q_by_name, links):
    model = pin.buildModelFromXML(urdf_text)
    data = model.createData()
    q = pin.neutral(model)
    for jid in range(1, model.njoints):
        name, joint = model.names[jid], model.joints[jid]
        value = q_by_name[name]
        if joint.nq == 2:  # continuous joints are (cos, sin) in pinocchio
            q[joint.idx_q : joint.idx_q + 2] = [np.cos(value), np.sin(value)]
        else:
            q[joint.idx_q] = value
    pin.framesForwardKinematics(model, data, q)
    return np.stack([data.oMf[model.getFrameId(link, pin.BODY)].homogeneous for link in links])


def random_configs(robot, rng, n):
    limits = np.array([(lo if np.isfinite(lo) else -np.pi, hi if np.isfinite(hi) else np.pi) for lo, hi in robot.joint_limits])
    return rng.uniform(limits[:, 0], limits[:, 1], size=(n, robot.num_dof))


def check_against_pinocchio(urdf_text, n=20, seed=0):
    robot = tacdex_core.Robot.from_urdf_string(urdf_text)
    q = random_configs(robot, np.random.default_rng(seed), n)
    ours = robot.link_poses(q)
    assert ours.shape == (n, len(robot.link_names), 4, 4) and ours.dtype == np.float64
    for i in range(n):
        theirs = pinocchio_link_poses(urdf_text, dict(zip(robot.joint_names, q[i])), robot.link_names)
        np.testing.assert_allclose(ours[i][:, :3, 3], theirs[:, :3, 3], atol=1e-9, rtol=0)
        np.testing.assert_allclose(ours[i][:, :3, :3], theirs[:, :3, :3], atol=1e-9, rtol=0)


def test_reference_urdf_matches_pinocchio(reference_dir):
    text = (reference_dir / "jaka_leap_paxini.urdf").read_text()
    robot = tacdex_core.Robot.from_urdf_string(text)
    assert robot.num_dof == 22 and robot.root_link == "Link_0"
    check_against_pinocchio(text, n=50)


def link(name):
    return f'<link name="{name}"/>'


def joint(name, kind, parent, child, xyz, rpy, axis="0 0 1", limits=(-2.0, 2.0)):
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
        f'<limit lower="{limits[0]}" upper="{limits[1]}" effort="1" velocity="1"/></joint>'
    )


def quadruped_urdf():
    """A body with four 3-joint legs, oblique axes and offsets: a branching tree."""
    parts = [link("body")]
    for i, (x, y) in enumerate([(0.2, 0.1), (0.2, -0.1), (-0.2, 0.1), (-0.2, -0.1)]):
        parts += [link(f"hip{i}"), link(f"thigh{i}"), link(f"shank{i}"), link(f"foot{i}")]
        parts.append(joint(f"hip_{i}", "revolute", "body", f"hip{i}", f"{x} {y} 0", "0.1 0 0", "1 0 0"))
        parts.append(joint(f"thigh_{i}", "revolute", f"hip{i}", f"thigh{i}", "0 0.05 0", "0 0.2 0.1", "0 1 0"))
        parts.append(joint(f"knee_{i}", "continuous", f"thigh{i}", f"shank{i}", "0 0 -0.2", "0 0 0", "0 0.6 0.8"))
        parts.append(joint(f"foot_{i}", "fixed", f"shank{i}", f"foot{i}", "0 0 -0.2", "0.3 0 0"))
    return '<robot name="quadruped">' + "".join(parts) + "</robot>"


def gantry_arm_urdf():
    """Prismatic axes, an oblique revolute and a continuous wrist."""
    parts = [link(n) for n in ["base", "carriage", "column", "upper", "fore", "hand"]]
    parts.append(joint("slide_x", "prismatic", "base", "carriage", "0 0 0.1", "0 0 0", "1 0 0", (-0.5, 0.5)))
    parts.append(joint("lift", "prismatic", "carriage", "column", "0.05 0 0", "0 0 0.3", "0.2 0.3 0.9", (0.0, 0.4)))
    parts.append(joint("shoulder", "revolute", "column", "upper", "0 0 0.2", "1.2 -0.4 0.3", "0 1 0"))
    parts.append(joint("elbow", "revolute", "upper", "fore", "0.3 0 0", "0 0 0", "1 1 0"))
    parts.append(joint("wrist", "continuous", "fore", "hand", "0.25 0.01 0", "0 1.5707963 0", "0 0 1"))
    return '<robot name="gantry">' + "".join(parts) + "</robot>"


@pytest.mark.parametrize("make", [quadruped_urdf, gantry_arm_urdf])
def test_other_robots_match_pinocchio(make):
    check_against_pinocchio(make(), n=30, seed=1)


def test_any_link_as_base():
    robot = tacdex_core.Robot.from_urdf_string(quadruped_urdf())
    q = random_configs(robot, np.random.default_rng(2), 5)
    world = robot.link_poses(q)
    foot = robot.link_names.index("foot2")
    from_foot = robot.link_poses(q, base="foot2")
    np.testing.assert_allclose(from_foot, np.linalg.inv(world[:, foot])[:, None] @ world, atol=1e-12)


def test_mimic_joint_follows_leader():
    parts = [link(n) for n in ["base", "a", "b"]]
    parts.append(joint("leader", "revolute", "base", "a", "0 0 0", "0 0 0"))
    mimic = joint("follower", "revolute", "base", "b", "0.1 0 0", "0 0 0")
    mimic = mimic.replace("</joint>", '<mimic joint="leader" multiplier="-2.0" offset="0.25"/></joint>')
    robot = tacdex_core.Robot.from_urdf_string('<robot name="m">' + "".join(parts) + mimic + "</robot>")
    assert robot.joint_names == ["leader"]
    poses = robot.link_poses(np.array([0.3]))
    angle = np.arctan2(poses[2][1, 0], poses[2][0, 0])
    assert abs(angle - (-2.0 * 0.3 + 0.25)) < 1e-12
