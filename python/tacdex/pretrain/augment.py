"""The rotation augmentation, in torch: one random base rotation per sample applied to the
sensor poses (position columns 0:3 and Euler columns 3:6 of the node features) and to the
net-force target; local forces (sensor frame) and canonical taxel coordinates are
unchanged. Euler angles are extrinsic x-y-z (scipy's ``'xyz'``) divided by pi, as in the
features. Computed in float64, returned in the input dtype."""
from __future__ import annotations

import math

import torch


def euler_xyz_to_matrix(e: torch.Tensor) -> torch.Tensor:
    """Extrinsic x-y-z Euler angles (..., 3) in radians -> rotation matrices (..., 3, 3):
    R = Rz(c) @ Ry(b) @ Rx(a)."""
    a, b, c = e.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    r = torch.stack([
        cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa,
        sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa,
        -sb, cb * sa, cb * ca,
    ], dim=-1)
    return r.reshape(*e.shape[:-1], 3, 3)


def matrix_to_euler_xyz(r: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> extrinsic x-y-z Euler angles (..., 3), a and c in
    (-pi, pi], b in [-pi/2, pi/2] (scipy's convention away from gimbal lock)."""
    a = torch.atan2(r[..., 2, 1], r[..., 2, 2])
    b = torch.asin((-r[..., 2, 0]).clamp(-1.0, 1.0))
    c = torch.atan2(r[..., 1, 0], r[..., 0, 0])
    return torch.stack([a, b, c], dim=-1)


def random_rotations(n: int, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """(n, 3, 3) float64: Euler angles uniform in [0, 2pi) (the published augmentation; not
    uniform on SO(3))."""
    e = torch.rand(n, 3, generator=generator, dtype=torch.float64) * (2 * math.pi)
    return euler_xyz_to_matrix(e).to(device)


def rotate_features(x: torch.Tensor, rot: torch.Tensor, net_force: torch.Tensor | None = None,
                    taxel_positions: bool = False):
    """Rotate the base frame of node features (B, N, F>=6) whose columns 0:3 are a position
    in the base frame (sensor origin for the canonical layout, taxel position for raw9) and
    columns 3:6 the sensor's Euler angles / pi; ``rot`` (B, 3, 3). Returns the rotated
    features and, if given, the rotated net force (B, 3). ``taxel_positions``: columns 6:9
    are base-frame positions too (the "no_cr" layout) and rotate with the base."""
    dt = x.dtype
    r = rot.to(torch.float64)
    x64 = x.to(torch.float64)
    pos = torch.einsum("bij,bnj->bni", r, x64[..., 0:3])
    rs = euler_xyz_to_matrix(x64[..., 3:6] * math.pi)
    eul = matrix_to_euler_xyz(r.unsqueeze(1) @ rs) / math.pi
    rest = x64[..., 6:]
    if taxel_positions:
        rest = torch.cat([torch.einsum("bij,bnj->bni", r, rest[..., 0:3]), rest[..., 3:]], dim=-1)
    out = torch.cat([pos, eul, rest], dim=-1).to(dt)
    if net_force is None:
        return out
    nf = torch.einsum("bij,bj->bi", r, net_force.to(torch.float64)).to(net_force.dtype)
    return out, nf
