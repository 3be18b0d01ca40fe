"""The [arm pose 7 | hand joints] vectors that proprioception and actions share: the wrist's
position and wxyz quaternion, then the hand's joints in driver order."""
from __future__ import annotations

ARM_POSE_NAMES = ("wrist_x", "wrist_y", "wrist_z", "wrist_qw", "wrist_qx", "wrist_qy", "wrist_qz")


def arm_hand_dim(hand) -> int:
    """Width of the [arm position 3 | quaternion 4 | hand joints] vectors (proprioception and
    actions) for `hand` (a Hand, a shipped name or a description path)."""
    from ..tactile import as_hand

    return len(ARM_POSE_NAMES) + int(as_hand(hand).num_joints)


def arm_hand_layout(dim: int) -> tuple[list, list]:
    """(names, quantity kinds) of the [arm position 3 | quaternion 4 | hand joints] vectors that
    proprioception and actions share; kinds pick the normaliser's range floors."""
    n_joints = dim - len(ARM_POSE_NAMES)
    if n_joints < 0:
        raise ValueError(f"an arm + hand vector needs at least {len(ARM_POSE_NAMES)} dims, got {dim}")
    names = list(ARM_POSE_NAMES) + [f"joint[{i}]" for i in range(n_joints)]
    kinds = ["m"] * 3 + ["quat"] * 4 + ["rad"] * n_joints
    return names, kinds
