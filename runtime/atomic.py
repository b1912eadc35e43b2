"""Atomic file writes: the one helper behind every artifact that must never be half-written.

::

    with atomic_write(path) as fh:   # a temporary file in path's folder
        fh.write(data)
    # here path holds all of data; after an exception it is as it was before

The data is flushed and fsynced before ``os.replace`` puts the file in place (atomic on
POSIX and Windows within one file system, hence the same folder), and the folder is fsynced
afterwards so that the rename survives a power cut. The file gets the usual permissions
(``0o666`` less the umask), not the ``0o600`` of a temporary file.

A temporary's name carries its writer's process id (``.NAME.PID.XXXX.tmp``; replay's output
folders ``.NAME.partial-PID-XXXX``). A writer killed with ``kill -9`` cannot delete its
temporary; the next write to the same name removes the temporaries of writers that are no
longer running (:func:`remove_stale_temporaries`), so a killed run leaves nothing behind once
the run is repeated or resumed.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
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


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def temp_prefix(target: Path, kind: str = "") -> str:
    """The start of a temporary's name for ``target`` written by this process."""
    return f".{target.name}.{kind}{os.getpid()}."


def remove_stale_temporaries(target: Path, kind: str = "") -> list[Path]:
    """Delete temporaries of ``target`` (files or folders named by :func:`temp_prefix`) whose
    writer process no longer runs; returns what was removed."""
    pattern = re.compile(re.escape(f".{target.name}.{kind}") + r"(\d+)\.")
    removed = []
    with contextlib.suppress(OSError):
        for entry in target.parent.iterdir():
            match = pattern.match(entry.name)
            if match is None or _alive(int(match.group(1))):
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    entry.unlink()
            removed.append(entry)
    return removed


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
    remove_stale_temporaries(target)
    fd, tmp_name = tempfile.mkstemp(prefix=temp_prefix(target), suffix=".tmp", dir=target.parent)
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


__all__ = ["atomic_write", "fsync_dir", "remove_stale_temporaries", "temp_prefix"]
