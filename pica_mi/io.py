"""Atomic file writes and locked JSON merges: the one place every output of pica-mi is
written through (checkpoints, run files, metrics, reports, images, head models).

* :func:`atomic_path` yields a temporary path in the destination folder and replaces the
  destination with it on success (``os.replace``), so a reader never sees a half-written
  file and a failed write (a full disk, Ctrl-C) leaves the old file as it was.
* :func:`atomic_write_bytes` / :func:`atomic_write_text` write whole files that way.
* :func:`locked_folder` holds an exclusive advisory lock on a folder while a JSON file in it
  is read, merged and replaced, so concurrent writers of one file lose nothing.
* :func:`check_output_folder` / :func:`check_output_file` say, before any work, why an
  output location cannot be written (a file where a folder should be, a read-only folder).
"""
from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "locked_folder",
           "check_output_folder", "check_output_file"]


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically,
    on error it is removed. Creates the parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "xb") as f:
            f.write(data)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


@contextmanager
def locked_folder(path: str | os.PathLike) -> Iterator[None]:
    """Exclusive advisory lock (``flock``) on the folder of ``path`` for the duration of the
    block. Leaves no lock file behind; where the platform or file system cannot lock a
    folder the block runs unlocked."""
    folder = Path(path).parent
    folder.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl

        fd = os.open(folder, os.O_RDONLY)
    except (ImportError, OSError):  # pragma: no cover - not POSIX
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # pragma: no cover - e.g. a file system without flock
            pass
        yield
    finally:
        os.close(fd)          # closing releases the lock


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def check_output_folder(path: str | os.PathLike, option: str = "--out") -> Path:
    """ValueError naming the problem when ``path`` cannot become an output folder: it is a
    file, a file stands where one of its parents should be, or the nearest existing folder
    is not writable. Checked before any work, so nothing is computed for nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path}: {option} names a file, not a folder")
    base = _nearest_existing(path)
    if not base.is_dir():
        raise ValueError(f"{base}: is a file, so {option} {path} cannot be made")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ValueError(f"{base}: not writable ({option} {path})")
    return path


def check_output_file(path: str | os.PathLike, option: str = "--out") -> Path:
    """As :func:`check_output_folder`, for a file to be written: ``path`` must not be a
    folder, and its folder must be one that can be made and written."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: {option} names a folder, not a file")
    check_output_folder(path.parent, option)
    return path
