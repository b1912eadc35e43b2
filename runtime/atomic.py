"""Atomic file writes: the one helper behind every artifact that must never be half-written.

::

    with atomic_write(path) as fh:   # a temporary file in path's folder
        fh.write(data)
    # here path holds all of data; after an exception it is as it was before

The data is flushed and fsynced before ``os.replace`` puts the file in place (atomic on
POSIX and Windows within one file system, hence the same folder), and the folder is fsynced
afterwards so that the rename survives a power cut. The file gets the usual permissions
(``0o666`` less the umask), not the ``0o600`` of a temporary file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fsync_dir(directory: str | os.PathLike[str]) -> None:
    """Make a rename or a new entry in ``directory`` durable (best effort: some file systems
    cannot open or fsync a folder)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Write ``path`` atomically: yields a binary file open on a temporary file beside it.

    On a clean exit the file is flushed, fsynced and moved over ``path``; on an exception it
    is deleted and ``path`` is left untouched. The temporary file's name is ``fh.name`` (a
    caller may read it back before the exit, e.g. to verify what it wrote). Missing parent
    folders are created.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        with open(tmp_name, "w+b") as fh:  # by name, so that fh.name is the temporary path
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp_name, 0o666 & ~_umask())
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise
    fsync_dir(target.parent)


__all__ = ["atomic_write", "fsync_dir"]
