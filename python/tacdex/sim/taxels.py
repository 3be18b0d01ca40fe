"""PaXini-like taxel model: contact forces on a pad -> raw counts of its 15 taxels.

Pipeline for one frame, per pad:

1. every contact on the pad gives a point `c` (sensor frame) and the force the touching
   body exerts on the pad, `f` (link axes, N; the pad's outward normal is the link's -x,
   so a press is +x);
2. `f` is spread over the pad's taxels by a normalised Gaussian kernel around `c`,
   `w_i = exp(-|p_i - c|^2 / 2 s^2) / sum_j ...`, with a contact-patch width that grows
   with the normal force (Hertz: radius ~ F^(1/3)), `s = sigma * (1 + Fn / growth_n)^(1/3)`.
   The kernel is normalised, so the taxel forces of a pad sum to its contact force exactly
   (up to float rounding) before quantisation;
3. link axes -> sensor axes with the description's `force_axes` (PaXini: x and z swapped,
   so the normal count axis z is the link's x);
4. counts = force / newtons_per_count (0.1 N), plus Gaussian noise (in counts), rounded,
   saturated like the GEN2 wire: shear x, y int8 [-128, 127], normal z uint8 [0, 255]
   (a pad cannot report pull, so negative normals read 0).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

#: GEN2 wire ranges per sensor axis (x, y shear int8; z normal uint8).
COUNT_MIN = np.array([-128, -128, 0], dtype=np.int16)
COUNT_MAX = np.array([127, 127, 255], dtype=np.int16)


@dataclass
class TaxelConfig:
    sigma_m: float = 0.0025  # kernel width at a light touch (taxel pitch is ~4.5 mm)
    growth_n: float = 2.0  # normal force at which the patch radius has grown by 2^(1/3)
    noise_counts: float = 0.4  # std of additive Gaussian noise, counts (0: noiseless)
    quantize: bool = True

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class TaxelModel:
    """Spreads pad contact forces over taxels and quantises them like the real sensor."""

    def __init__(self, taxels: np.ndarray, force_axes: np.ndarray, newtons_per_count: np.ndarray, config: TaxelConfig | None = None):
        self.taxels = np.asarray(taxels, dtype=np.float64)  # (S,15,3) sensor frame, m
        self.force_axes = np.asarray(force_axes, dtype=np.float64)  # (S,3,3) sensor -> link
        self.newtons_per_count = np.asarray(newtons_per_count, dtype=np.float64)  # (S,)
        self.config = config or TaxelConfig()
        self.num_sensors, self.per_sensor = self.taxels.shape[:2]

    @property
    def num_taxels(self) -> int:
        return self.num_sensors * self.per_sensor

    def weights(self, sensor: int, point: np.ndarray, normal_force: float) -> np.ndarray:
        """Kernel weights (15,) of a contact at `point` (sensor frame) on `sensor`; sum 1."""
        c = self.config
        s = c.sigma_m * (1.0 + max(normal_force, 0.0) / c.growth_n) ** (1.0 / 3.0)
        d2 = np.sum((self.taxels[sensor] - point) ** 2, axis=1)
        logw = -(d2 - d2.min()) / (2.0 * s * s)  # shift so the nearest taxel has weight 1: no underflow
        w = np.exp(logw)
        return w / w.sum()

    def spread(self, sensors: np.ndarray, points: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """Taxel forces (T,3) in link axes, N, from K contacts: sensor index (K,), contact
        point in that sensor's frame (K,3), force on the pad in link axes (K,3)."""
        out = np.zeros((self.num_sensors, self.per_sensor, 3))
        for s, p, f in zip(np.asarray(sensors, int), np.asarray(points, float), np.asarray(forces, float)):
            out[s] += self.weights(s, p, f[0])[:, None] * f[None, :]
        return out.reshape(-1, 3)

    def to_sensor_axes(self, link_forces: np.ndarray) -> np.ndarray:
        """(T,3) link-axes forces -> (T,3) sensor-axes forces (N)."""
        f = np.asarray(link_forces, float).reshape(self.num_sensors, self.per_sensor, 3)
        # link = A @ sensor  ->  sensor = A^T @ link (A is a permutation / rotation)
        return np.einsum("sji,stj->sti", self.force_axes, f).reshape(-1, 3)

    def counts(self, link_forces: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Raw counts (T,3) int16 in sensor axes, as the driver logs them (float64 with
        `quantize=False`)."""
        f = self.to_sensor_axes(link_forces).reshape(self.num_sensors, self.per_sensor, 3)
        x = f / self.newtons_per_count[:, None, None]
        c = self.config
        if c.noise_counts > 0 and rng is not None:
            x = x + rng.normal(0.0, c.noise_counts, size=x.shape)
        x = np.clip(x, COUNT_MIN, COUNT_MAX).reshape(-1, 3)
        if not c.quantize:
            return x  # float counts, for analysis
        return np.rint(x).astype(np.int16)
