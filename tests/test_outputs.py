"""Safe output writing (seethrough.outputs): checks before work, no leftovers, permissions."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from seethrough.outputs import atomic_dir, atomic_file, check_target


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith((".tmp", ".old")))


@pytest.mark.parametrize("bad", ["", " ", ".", "..", "sub/.", "sub/.."])
def test_unusable_names_are_refused_naming_the_option(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ValueError, match="--out: expected a file or folder name"):
        check_target(os.path.join(tmp_path, bad) if bad.strip() else bad, name="--out")


def test_parent_that_is_a_file_and_file_target_that_is_a_folder(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ValueError, match="afile is a file, not a folder"):
        check_target(tmp_path / "afile" / "b.csv", name="--baseline")
    (tmp_path / "adir").mkdir()
    with pytest.raises(ValueError, match="expected a file, but it is an existing folder"):
        check_target(tmp_path / "adir", force=True)
    with pytest.raises(FileExistsError, match="--force"):
        check_target(tmp_path / "adir", kind="folder")
    assert check_target(tmp_path / "adir", kind="folder", force=True) == tmp_path / "adir"


def test_files_and_folders_get_the_umask_permissions(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        with atomic_file(tmp_path / "a.csv") as tmp:
            tmp.write_text("x\n")
        with atomic_dir(tmp_path / "out") as tmp:
            (tmp / "b.txt").write_text("y\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.csv").stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == 0o750
    assert _leftovers(tmp_path) == []


def test_a_failed_rename_leaves_nothing_behind_and_the_old_target_intact(
        tmp_path: Path, monkeypatch) -> None:
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("old")
    real_rename = Path.rename

    def failing(self, dest):
        if Path(dest) == target and self.name.endswith(".tmp"):
            msg = "simulated failure of the final rename"
            raise OSError(msg)
        return real_rename(self, dest)

    monkeypatch.setattr(Path, "rename", failing)
    with pytest.raises(OSError, match="simulated"), atomic_dir(target, force=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["old.txt"]
    assert _leftovers(tmp_path) == []

    def failing_replace(src, dst):
        msg = "simulated failure of os.replace"
        raise OSError(msg)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="simulated"), atomic_file(tmp_path / "c.csv") as tmp:
        tmp.write_text("z")
    assert not (tmp_path / "c.csv").exists() and _leftovers(tmp_path) == []
