"""The rules the test suite itself follows (tests/conftest.py)."""
from __future__ import annotations

import pytest

from conftest import require_reference


@pytest.mark.parametrize("ci", ["true", "1"])
def test_missing_reference_fails_under_ci(monkeypatch, ci):
    monkeypatch.setenv("CI", ci)
    with pytest.raises(pytest.fail.Exception, match="no_such_file.*CI is set"):
        require_reference("no_such_file.npz")


@pytest.mark.parametrize("ci", [None, "", "false", "0"])
def test_missing_reference_skips_elsewhere(monkeypatch, ci):
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    with pytest.raises(pytest.skip.Exception, match="no_such_file"):
        require_reference("no_such_file.npz")
