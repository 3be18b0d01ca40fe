"""Shared test fixtures. Reference files live in ../shared/reference: a test that needs
them skips with the reason when they are absent, except under CI (`CI` set), where
../shared is part of the checkout and a missing file is a broken set-up, so it fails."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference"


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def require_reference(name: str = "") -> Path:
    """REFERENCE / name, which must exist: skip when it does not, fail under CI."""
    path = REFERENCE / name
    if not path.exists():
        msg = f"reference material not found at {path} (../shared is absent)"
        if in_ci():
            pytest.fail(f"{msg}; CI is set, where ../shared must be present", pytrace=False)
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    return require_reference()


def as_sets(overrides) -> list[str]:
    """["a.b=1", ...] as command-line flags: ["--set", "a.b=1", ...]."""
    return [flag for item in overrides for flag in ("--set", item)]
