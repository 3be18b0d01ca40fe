"""One way to write a file (tacdex.runstate.atomic_write and the helpers on it): the file
appears whole or not at all, a failed write leaves nothing behind, and no other module
renames its own temporaries."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from tacdex import runstate

PACKAGE = Path(runstate.__file__).parent
# Writers still on their own temporary names: none left.
NOT_YET_CONVERTED: set = set()


def test_helpers_write_whole_files(tmp_path):
    runstate.atomic_write_bytes(b"\x00\x01", tmp_path / "a.bin")
    runstate.atomic_write_json({"b": (1, 2)}, tmp_path / "b.json")
    runstate.atomic_write_text("old", tmp_path / "c.txt")
    runstate.atomic_write_text("new", tmp_path / "c.txt")
    assert (tmp_path / "a.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "b.json").read_text() == '{\n  "b": [\n    1,\n    2\n  ]\n}\n'
    assert (tmp_path / "c.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.json", "c.txt"]


def test_a_failed_write_keeps_the_old_file_and_no_temporary(tmp_path):
    runstate.atomic_write_text("old", tmp_path / "f.txt")

    def half_then_fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        runstate.atomic_write(tmp_path / "f.txt", half_then_fail)
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"] and (tmp_path / "f.txt").read_text() == "old"


def test_keep_suffix_lets_a_writer_pick_the_format(tmp_path):
    seen = []
    runstate.atomic_write(tmp_path / "plot.png", lambda tmp: (seen.append(tmp.suffix), tmp.write_bytes(b"")), keep_suffix=True)
    assert seen == [".png"]


def test_replace_directory_swaps_a_finished_tree(tmp_path):
    for name, text in (("out", "old"), ("new", "new")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "f").write_text(text)
    runstate.replace_directory(tmp_path / "new", tmp_path / "out")
    assert [p.name for p in tmp_path.iterdir()] == ["out"] and (tmp_path / "out" / "f").read_text() == "new"


def test_no_module_renames_its_own_temporaries():
    pattern = re.compile(r"os\.replace\(|\.replace\((path|dst|conf|out)\)|\.rename\(|\.part[\".]")
    offenders = sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
                       if p.name != "runstate.py" and pattern.search(p.read_text()))
    assert set(offenders) - NOT_YET_CONVERTED == set(), f"write through tacdex.runstate.atomic_write instead: {offenders}"
    assert NOT_YET_CONVERTED <= set(offenders), "a listed module no longer writes its own temporaries: drop it from the list"
