"""The decision probe's read-out and teacher-forced measurements on small synthetic data."""
from collections import deque

import numpy as np

from tacdex.data.replay_buffer import ReplayBuffer
from tacdex.data.synthetic import synthetic_episodes
from tacdex.experiments.decision_probe import class_means_accuracy, feature_readouts, ridge_accuracy, teacher_forced


def test_ridge_accuracy_reads_a_separable_label_and_not_noise():
    rng = np.random.default_rng(0)
    group = np.repeat(np.arange(40), 5)
    y = group % 2 == 0
    X = rng.normal(size=(200, 30))
    X[:, 3] += 4.0 * y  # one informative column among noise (Bayes accuracy 0.98)
    assert ridge_accuracy(X, y, group, 0.01) > 0.9
    assert abs(ridge_accuracy(X[:, 4:], y, group, 0.01) - 0.5) < 0.15


def test_class_means_miss_a_label_that_only_the_covariance_carries():
    """x0 = s + label, x1 = s, with s a large shared spread: the classes' means differ along
    x0 only, where s drowns the label; x0 - x1 is the label itself. The ridge regression
    reads it, the class means do not. With the label in a column of its own, both do."""
    rng = np.random.default_rng(0)
    group = np.arange(400)
    y = group % 2 == 0
    s = rng.normal(size=400) * 10.0
    noise = rng.normal(size=(400, 5))
    hidden = np.c_[s + np.where(y, 1.0, -1.0), s, noise]
    assert ridge_accuracy(hidden, y, group, 0.001) > 0.95
    assert class_means_accuracy(hidden, y, group) < 0.65
    plain = np.c_[np.where(y, 1.0, -1.0) + 0.3 * rng.normal(size=400), noise]
    assert class_means_accuracy(plain, y, group) > 0.95


def _buffer(n=6, length=12):
    eps = synthetic_episodes(n, length, image_size=(16, 16))
    for i, ep in enumerate(eps):
        ep["privileged"] = np.tile([float(i % 2), 0.0], (length, 1))
    return ReplayBuffer.from_episodes(eps)


class _FakePolicy:
    """Plans a chunk whose y drifts by `sign(privileged[0] - 0.5)` (or always +y)."""
    observation_keys = ("privileged",)

    def __init__(self, follows_label: bool):
        self.follows_label = follows_label

    def reset(self, seed=None):
        self.actions = deque()

    def act(self, obs):
        side = (1.0 if obs["privileged"][0] > 0.5 else -1.0) if self.follows_label else 1.0
        self.actions = deque(np.c_[np.zeros(4), side * np.arange(1, 5) * 0.01, np.zeros(4)])
        return np.zeros(3)


def test_teacher_forced_counts_the_side_a_policy_plans_against_the_label():
    buf = _buffer()
    assert teacher_forced(_FakePolicy(True), buf, range(6), step=5)["right"] == 6
    always_plus = teacher_forced(_FakePolicy(False), buf, range(6), step=5)
    assert always_plus["right"] == 3 and always_plus["n"] == 6  # right on the three labelled +y


def test_feature_readouts_give_one_row_per_step_and_input():
    rows = feature_readouts(_buffer(10, 6), steps=[2, 4])
    assert {r["step"] for r in rows} == {2, 4}
    assert {"node embeddings, flattened", "raw counts (flat)", "each pad's contact moments"} <= {r["input"] for r in rows}
    assert all(0.0 <= r["best"] <= 1.0 and 0.0 <= r["class_means"] <= 1.0 and r["width"] > 0 for r in rows)
