"""Writing outputs safely: to a temporary path beside the target, then renamed.

A failed run leaves no half-written file or folder, and nothing is
overwritten unless ``force=True``.  The target is checked before any work
(:func:`check_target`): a usable name, a parent that is (or can become) a
folder, and, for a file, not an existing folder.  The files and folders
written get the permissions of a plain ``open``/``mkdir`` (0666 / 0777 less
the umask), not the owner-only ones of :mod:`tempfile`, so that a map server
running as another user can read the maps.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _umask() -> int:
    """The process umask, read without changing it (Linux), else by setting it back."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # (a short window in which another thread sees 0o022)
    os.umask(mask)
    return mask


def check_target(target: str | os.PathLike[str], *, force: bool = False,
                 kind: str = "file", name: str = "output path") -> Path:
    """The output path ``target`` as a Path, once it is known to be writable as ``kind``.

    Raises ``ValueError`` (naming ``name``, e.g. the command-line option) for an
    empty name, ``.`` or ``..``, a parent that is an existing file, or
    (``kind="file"``) a target that is an existing folder; ``FileExistsError``
    when it exists and ``force`` is false.
    """
    raw = os.fspath(target)
    path = Path(raw)
    if not raw.strip() or path.name in ("", ".", "..") or raw.endswith(("/.", "/..")):
        msg = f"{name}: expected a file or folder name, got {raw!r}"
        raise ValueError(msg)
    for parent in (path.parent, *path.parent.parents):
        if parent.exists():
            if not parent.is_dir():
                msg = f"{name} {raw}: {parent} is a file, not a folder"
                raise ValueError(msg)
            break
    if kind == "file" and path.is_dir():
        msg = f"{name} {raw}: expected a file, but it is an existing folder"
        raise ValueError(msg)
    if path.exists() and not force:
        msg = (f"{path} already exists; pass force=True (--force on the command line) "
               "to replace it")
        raise FileExistsError(msg)
    return path


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike[str], *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that becomes ``target`` when the block succeeds.

    On an exception (in the block or in the final rename) the temporary
    folder is removed and ``target`` is left as it was.
    """
    target = check_target(target, force=force, kind="folder")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        tmp.chmod(0o777 & ~_umask())
        if target.exists():
            old = target.with_name(f".{target.name}.old")
            _remove(old)
            target.rename(old)
            try:
                tmp.rename(target)
            except BaseException:
                old.rename(target)
                raise
            _remove(old)
        else:
            tmp.rename(target)
    except BaseException:
        _remove(tmp)
        raise


@contextlib.contextmanager
def atomic_file(
    target: str | os.PathLike[str], *, force: bool = False, mode: str = "w"
) -> Iterator[Path]:
    """Yield a temporary file path that replaces ``target`` when the block succeeds."""
    target = check_target(target, force=force, kind="file")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        tmp.chmod(0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
