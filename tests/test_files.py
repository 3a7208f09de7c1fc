"""cogsym.files: a write that fails keeps the old file."""

from __future__ import annotations


import pytest

from cogsym.files import atomic_open



def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "table.md"
    target.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as fh:
            fh.write("half of the new")
            raise RuntimeError("disk full")
    assert target.read_text() == "old\n" and list(tmp_path.iterdir()) == [target]
