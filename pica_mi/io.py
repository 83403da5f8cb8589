"""Atomic file writes and locked JSON merges: the one place every output of pica-mi is
written through (checkpoints, run files, metrics, reports, images, head models).

* :func:`atomic_path` yields a temporary path in the destination folder and replaces the
  destination with it on success (``os.replace``), so a reader never sees a half-written
  file and a failed write (a full disk, Ctrl-C) leaves the old file as it was.
* :func:`atomic_write_bytes` / :func:`atomic_write_text` write whole files that way.
* :func:`locked_folder` holds an exclusive advisory lock on a folder while a JSON file in it
  is read, merged and replaced, so concurrent writers of one file lose nothing.
"""
from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "locked_folder"]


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
