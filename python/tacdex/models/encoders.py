"""Tactile encoders behind one interface: a batch of featurised frames in, (B, D) out.

Every encoder is a :class:`TactileEncoder`: ``forward(tac)`` takes a dict of the
``tacdex_core`` featurize keys batched as float32 tensors (for T taxels: ``canonical``
(B,T,12), ``raw9`` (B,T,9), ``taxel_xyz`` (B,T,3), ``flat_force`` (B,3T), ``tactile_image``
(B,3,H,W), ...), reads only the keys in ``input_keys``, and returns (B, out_dim). Sizes
that depend on the hand (T, the feature columns) come from ``hand`` (a ``tacdex_core.Hand``,
a shipped hand's name or a description path; default the shipped hand).
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

import torch
import torch.nn as nn

from ..tactile import HandLike, as_hand
from .gat import GATEncoder


class TactileEncoder(nn.Module):
    """Base class: ``input_keys`` (featurize keys read), ``out_dim`` (feature size)."""

    input_keys: tuple[str, ...] = ()
    out_dim: int = 0
    name: str = ""

    def pretrained_part(self) -> nn.Module:
        """The part a pretraining checkpoint initialises (the policy trains it at
        `tactile.lr`, the rest at the policy's rate, and `tactile.freeze` freezes it): the
        whole encoder unless overridden."""
        return self

    # forward(tac) == head(frozen_features(tac)); frozen_features reads only the
    # pretrained part, so with that part frozen, training can compute it once per frame
    def frozen_features(self, tac: dict) -> torch.Tensor:
        """What the pretrained part makes of `tac`: (B, F)."""
        return self(tac)

    def head(self, z: torch.Tensor) -> torch.Tensor:
        """The rest of the encoder on `frozen_features`' output: (B, F) -> (B, out_dim)."""
        return z

    @property
    def frozen_dim(self) -> int:
        """F, the width of `frozen_features`' output."""
        return int(self.out_dim)

    def _check(self, tac: dict) -> None:
        missing = [k for k in self.input_keys if k not in tac]
        if missing:
            raise KeyError(f"{type(self).__name__} needs tactile keys {list(self.input_keys)}; missing {missing}")


# ----------------------------------------------------------------------------- GAT family

GAT_FEATURES = {
    # name: (input keys, the featurize key whose columns the nodes carry)
    "canonical": (("canonical",), "canonical"),
    "raw9": (("raw9",), "raw9"),
    "no_cr": (("canonical", "taxel_xyz"), "canonical"),
}


def _check_feature(feature: str) -> None:
    if feature not in GAT_FEATURES:
        raise ValueError(f"unknown GAT feature layout {feature!r}; choose from {sorted(GAT_FEATURES)}")


def gat_feature_dim(feature: str, layout: dict) -> int:
    """Node feature width of a GAT feature layout, from ``hand.feature_layout()``."""
    _check_feature(feature)
    return int(layout[GAT_FEATURES[feature][1]]["force"].stop)


def gat_node_features(tac: dict, feature: str, layout: Optional[dict] = None) -> torch.Tensor:
    """The GAT input for one of the feature layouts (``layout``: ``hand.feature_layout()``,
    default the shipped hand's):

    * ``canonical``: the canonical representation as is;
    * ``raw9``: [taxel xyz (palm) | euler / pi | raw / divisor];
    * ``no_cr``: the canonical layout with the taxels' raw positions (palm frame, metres)
      in place of the canonical taxel coordinates (its "taxel" columns)."""
    _check_feature(feature)
    if feature == "no_cr":
        taxel = (layout or as_hand().feature_layout())["canonical"]["taxel"]
        c = tac["canonical"]
        return torch.cat([c[..., :taxel.start], tac["taxel_xyz"].to(c.dtype), c[..., taxel.stop:]], dim=-1)
    return tac[GAT_FEATURES[feature][1]]


READOUTS = ("flatten", "sensor_mean", "sensor_max", "contact_moments")
#: per pad of the contact_moments readout: centre (3), second central moments (6), log total pressure (1)
MOMENT_FEATURES = 10


def pad_sizes(hand) -> torch.Tensor:
    """(S,) each pad's size at the hand's rest pose: the RMS distance of its taxels from their
    centre (metres), the unit of `contact_moments`, so that its features are of order one on any hand."""
    rest = torch.as_tensor(hand.featurize(np.zeros((1, hand.num_joints)), np.zeros((1, hand.num_taxels, 3)),
                                          keys=["taxel_xyz"])["taxel_xyz"][0], dtype=torch.float32)
    size = [(rest[a:a + n] - rest[a:a + n].mean(0)).pow(2).sum(1).mean().sqrt() for a, n in hand.sensor_taxels]
    return torch.stack(size).clamp_min(1e-6)


def pressure_moments(x: torch.Tensor, force_cols: slice, xyz: torch.Tensor, sensor_taxels, pad_size: torch.Tensor) -> torch.Tensor:
    """`contact_moments` with the pressure on each taxel taken as the norm of node features x
    (B, T, F)'s force columns."""
    pressure = x[..., force_cols].norm(dim=-1)
    return contact_moments(pressure, xyz.to(pressure.dtype), sensor_taxels, pad_size)


def contact_moments(pressure: torch.Tensor, xyz: torch.Tensor, sensor_taxels, pad_size: torch.Tensor) -> torch.Tensor:
    """Each pad's contact as a shape: the pressure-weighted centre of its taxels' palm-frame
    positions and their weighted second central moments, relative to the pad's centre and in
    units of its size (`pad_size` (S,)), and the log of its total pressure. pressure (B, T) >= 0,
    xyz (B, T, 3) -> (B, S * MOMENT_FEATURES).

    Why: a contact's shape (a line along one axis or the other, an edge, a point) is a product of
    where the pressure is and where the taxels are, normalised by how hard the pad is pressed.
    On ridge the two shapes differ in the class means of the flattened GAT embeddings by
    almost nothing (a nearest-class-mean read-out: 0.46-0.52, standardised; a ridge regression
    that inverts their covariance: 0.86), and a policy's gradient follows class means first: in
    3000-12000 steps it memorised episodes instead. The weighted moments read it at 0.89 by class
    means (results/ridge/decision_probe_features_s21.txt). They are a hand-computed statistic of
    the taxels, not something an encoder learnt: rows that read them are labelled for it."""
    iu = torch.triu_indices(3, 3, device=xyz.device)
    out = []
    for s, (a, n) in enumerate(sensor_taxels):
        w, p = pressure[:, a:a + n], xyz[:, a:a + n]
        rel = (p - p.mean(1, keepdim=True)) / pad_size[s]
        total = w.sum(1, keepdim=True)
        w = w / (total + 1e-6)
        centre = torch.einsum("bn,bni->bi", w, rel)
        d = rel - centre.unsqueeze(1)
        second = torch.einsum("bn,bni,bnj->bij", w, d, d)[:, iu[0], iu[1]]
        out.append(torch.cat([centre, second, torch.log(total + 1e-3)], -1))
    return torch.cat(out, 1)


class GATTactileEncoder(TactileEncoder):
    """GAT node embeddings (B, T, 128), read out and projected to ``proj_dim`` by one Linear.
    ``proj_dim=0`` returns the read-out embeddings.

    ``readout``:
    * ``flatten`` (the paper's, as adaptac-dex does): all T embeddings side by side, so the
      projection sees which taxel carries what;
    * ``sensor_mean``: each sensor pad's taxel embeddings averaged (B, S, 128), then side by
      side. The projection then sees each pad's contact as a whole, not where on the pad it
      lies: a 15x narrower projection that cannot tell episodes apart by contact placement;
    * ``sensor_max``: the same with each pad's element-wise maximum, which keeps a pad's
      strongest local response (a ridge under the thumb) however few taxels carry it;
    * ``contact_moments``: each pad's mean embedding beside :func:`contact_moments` of the
      pressure on its taxels (the force columns' norm, which the GAT reads) over their
      palm-frame positions (``taxel_xyz``, which it then reads too). The moments are computed
      by hand, not learnt: a policy with this readout is not the published one."""

    def __init__(self, feature: str = "canonical", proj_dim: int = 512, num_layers: int = 3, heads: int = 4,
                 channels: int = 32, edge_index: Optional[torch.Tensor] = None, backend: str = "dense",
                 num_nodes: Optional[int] = None, name: str = "", hand: HandLike = None, readout: str = "flatten"):
        super().__init__()
        _check_feature(feature)
        if readout not in READOUTS:
            raise ValueError(f"unknown GAT readout {readout!r}; choose from {list(READOUTS)}")
        hand = as_hand(hand)
        self.layout = hand.feature_layout()
        self.feature, self.input_keys, self.name = feature, GAT_FEATURES[feature][0], name or feature
        self.gat = GATEncoder(in_dim=gat_feature_dim(feature, self.layout), num_layers=num_layers, heads=heads,
                              channels=channels, edge_index=edge_index, num_nodes=num_nodes, backend=backend, hand=hand)
        num_nodes = self.gat.num_nodes
        self.readout = readout
        self.force_cols = self.layout[GAT_FEATURES[feature][1]]["force"]
        if readout == "contact_moments" and "taxel_xyz" not in self.input_keys:
            self.input_keys = self.input_keys + ("taxel_xyz",)
        if readout != "flatten":
            if sum(n for _, n in hand.sensor_taxels) != num_nodes:
                raise ValueError(f"readout {readout!r}: the hand's sensors hold {sum(n for _, n in hand.sensor_taxels)} "
                                 f"taxels, the graph has {num_nodes} nodes")
            # (S, T) averaging matrix: row s is 1/n over sensor s's taxels
            pool = torch.zeros(len(hand.sensor_taxels), num_nodes)
            for s, (start, n) in enumerate(hand.sensor_taxels):
                pool[s, start:start + n] = 1.0 / n
            self.register_buffer("pool", pool, persistent=False)
            self.sensor_slices = list(hand.sensor_taxels)
            flat = pool.shape[0] * self.gat.out_dim
            if readout == "contact_moments":
                self.register_buffer("pad_size", pad_sizes(hand), persistent=False)
                flat += len(self.sensor_slices) * MOMENT_FEATURES
        else:
            flat = num_nodes * self.gat.out_dim
        self.proj = nn.Linear(flat, proj_dim) if proj_dim else nn.Identity()
        self.out_dim = proj_dim or flat
        self.node_dim = self.gat.out_dim

    def pretrained_part(self) -> nn.Module:
        """What `load_pretrained` fills: the GAT (the projection is new, trained with the policy)."""
        return self.gat

    def node_embeddings(self, tac: dict) -> torch.Tensor:
        self._check(tac)
        return self.gat(gat_node_features(tac, self.feature, self.layout))

    def frozen_features(self, tac: dict) -> torch.Tensor:
        z = self.node_embeddings(tac).flatten(1)
        if self.readout == "contact_moments":  # computed here: they depend on the input alone
            x = gat_node_features(tac, self.feature, self.layout)
            z = torch.cat([z, pressure_moments(x, self.force_cols, tac["taxel_xyz"], self.sensor_slices, self.pad_size)], 1)
        return z

    @property
    def frozen_dim(self) -> int:
        return int(self.gat.num_nodes * self.node_dim + (len(self.sensor_slices) * MOMENT_FEATURES
                                                          if self.readout == "contact_moments" else 0))

    def head(self, z: torch.Tensor) -> torch.Tensor:
        if self.readout == "contact_moments":
            T, D = self.gat.num_nodes, self.node_dim
            pooled = self.pool.to(z.dtype) @ z[:, :T * D].reshape(z.shape[0], T, D)
            z = torch.cat([pooled.flatten(1), z[:, T * D:]], 1)
        elif self.readout == "sensor_mean":
            z = (self.pool.to(z.dtype) @ z.reshape(z.shape[0], self.gat.num_nodes, self.node_dim)).flatten(1)
        elif self.readout == "sensor_max":
            nodes = z.reshape(z.shape[0], self.gat.num_nodes, self.node_dim)
            z = torch.stack([nodes[:, s:s + n].amax(1) for s, n in self.sensor_slices], dim=1).flatten(1)
        return self.proj(z)

    def forward(self, tac: dict) -> torch.Tensor:
        return self.head(self.frozen_features(tac))


class ContactMomentsEncoder(TactileEncoder):
    """No learned encoder: each pad's :func:`contact_moments` (the pressure being the norm of
    the canonical layout's force columns, the positions ``taxel_xyz``) through one Linear to
    ``proj_dim``. A hand-computed touch input, for the rows that show what the moments alone
    do (the `dp-moments` method), beside the GAT readout that carries them with its embeddings."""

    input_keys = ("canonical", "taxel_xyz")

    def __init__(self, proj_dim: int = 512, hand: HandLike = None):
        super().__init__()
        hand = as_hand(hand)
        self.sensor_slices = list(hand.sensor_taxels)
        self.force_cols = hand.feature_layout()["canonical"]["force"]
        self.register_buffer("pad_size", pad_sizes(hand), persistent=False)
        self.proj = nn.Linear(len(self.sensor_slices) * MOMENT_FEATURES, proj_dim)
        self.out_dim = proj_dim
        self.name = "moments"

    def pretrained_part(self) -> nn.Module:
        return nn.Module()  # nothing is pretrained; "freeze" then caches the moments

    def frozen_features(self, tac: dict) -> torch.Tensor:
        self._check(tac)
        return pressure_moments(tac["canonical"], self.force_cols, tac["taxel_xyz"], self.sensor_slices, self.pad_size)

    @property
    def frozen_dim(self) -> int:
        return len(self.sensor_slices) * MOMENT_FEATURES

    def head(self, z: torch.Tensor) -> torch.Tensor:
        return self.proj(z)

    def forward(self, tac: dict) -> torch.Tensor:
        return self.head(self.frozen_features(tac))


# ----------------------------------------------------------------------------- HATO

class HATOEncoder(TactileEncoder):
    """HATO's tactile branch: the flattened forces (raw / divisor), optionally normalised by
    dataset statistics (``set_normalizer``), through an MLP [256, 64] with ELU. ``in_dim``
    defaults to the hand's flat_force width (3 per taxel)."""

    input_keys = ("flat_force",)

    def __init__(self, in_dim: Optional[int] = None, hidden: Sequence[int] = (256, 64), final_activation: bool = True,
                 hand: HandLike = None):
        super().__init__()
        if in_dim is None:
            in_dim = 3 * int(as_hand(hand).num_taxels)
        self.name = "hato"
        layers: list[nn.Module] = []
        d = in_dim
        for i, h in enumerate(hidden):
            layers.append(nn.Linear(d, h))
            if i < len(hidden) - 1 or final_activation:
                layers.append(nn.ELU())
            d = h
        self.mlp = nn.Sequential(*layers)
        self.out_dim = d
        self.register_buffer("mean", torch.zeros(in_dim))
        self.register_buffer("std", torch.ones(in_dim))

    @torch.no_grad()
    def set_normalizer(self, mean: torch.Tensor, std: torch.Tensor, eps: float = 1e-6) -> None:
        self.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(eps))

    # HATO has no pretrained part: what a frozen encoder caches is the normalised forces, so with
    # `tactile.freeze` the whole MLP still trains, and `tactile.window` averages the forces
    def pretrained_part(self) -> nn.Module:
        return nn.Module()

    def frozen_features(self, tac: dict) -> torch.Tensor:
        self._check(tac)
        return (tac["flat_force"].flatten(1) - self.mean) / self.std

    @property
    def frozen_dim(self) -> int:
        return int(self.mean.numel())

    def head(self, z: torch.Tensor) -> torch.Tensor:
        return self.mlp(z)

    def forward(self, tac: dict) -> torch.Tensor:
        return self.head(self.frozen_features(tac))


# ----------------------------------------------------------------------------- T-DEX

class TDexEncoder(TactileEncoder):
    """T-DEX's tactile branch: the whole-hand tactile image (B, 3, H, W) through a small CNN
    (any H, W: global average pooling), then a Linear to ``out_dim``. Pretrain it with BYOL
    (:mod:`tacdex.pretrain.byol`). ``weights_path`` loads a state dict for this CNN from a
    local file (e.g. converted ImageNet weights); nothing is downloaded."""

    input_keys = ("tactile_image",)

    def __init__(self, in_channels: int = 3, channels: Sequence[int] = (32, 64, 128), out_dim: int = 128,
                 weights_path: Optional[str] = None):
        super().__init__()
        self.name = "tdex"
        layers: list[nn.Module] = []
        c = in_channels
        for i, ch in enumerate(channels):
            layers += [nn.Conv2d(c, ch, 3, stride=1 if i == 0 else 2, padding=1), nn.BatchNorm2d(ch), nn.ReLU(inplace=True)]
            c = ch
        self.backbone = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.fc = nn.Linear(c, out_dim)
        self.out_dim = out_dim
        if weights_path:
            sd = torch.load(weights_path, map_location="cpu", weights_only=True)
            sd = sd.get("state_dict", sd)
            try:
                self.load_state_dict(sd, strict=True)
            except RuntimeError as err:
                raise ValueError(f"{weights_path}: not a state dict for this T-DEX CNN ({err})") from None

    def forward(self, tac: dict) -> torch.Tensor:
        self._check(tac)
        x = tac["tactile_image"]
        return self.fc(self.backbone(x))
