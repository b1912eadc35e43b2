"""The output folder, written atomically: everything goes into a hidden temporary folder next
to it that is renamed into place only when the replay succeeded."""

from __future__ import annotations

import contextlib
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

from mapless.runtime.atomic import remove_stale_temporaries, temp_prefix
from mapless.runtime.errors import MaplessRuntimeError


def _prepare_out_dir(out_dir: Path, overwrite: bool) -> Path:
    """Check ``out_dir`` may be written; return the temporary folder to write into."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise MaplessRuntimeError(f"output {str(out_dir)!r} exists and is not a folder")
        if any(out_dir.iterdir()) and not overwrite:
            raise MaplessRuntimeError(
                f"output folder {str(out_dir)!r} exists and is not empty; choose another --out "
                "or pass --force to replace it"
            )
    remove_stale_temporaries(out_dir, kind="partial-")  # left by a killed replay
    tmp = out_dir.parent / f"{temp_prefix(out_dir, 'partial-')}{uuid.uuid4().hex[:8]}"
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()
    except OSError as exc:
        raise MaplessRuntimeError(
            f"cannot create the output folder next to {str(out_dir)!r}: {exc.strerror or exc}"
        ) from None
    return tmp


def _commit_out_dir(tmp: Path, out_dir: Path) -> None:
    """Atomically (one rename) move the finished output into place."""
    old: Path | None = None
    if out_dir.exists():
        old = out_dir.parent / f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}"
        out_dir.rename(old)
    tmp.rename(out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def atomic_out_dir(out_dir: Path, overwrite: bool) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``out_dir`` only when the block succeeds.

    On any failure the temporary folder is removed, so a partial output never looks complete;
    write errors become a one-line MaplessRuntimeError.
    """
    tmp = _prepare_out_dir(out_dir, overwrite)
    try:
        yield tmp
        _commit_out_dir(tmp, out_dir)
    except OSError as exc:  # reading errors became MaplessRuntimeError inside open_bag
        shutil.rmtree(tmp, ignore_errors=True)
        raise MaplessRuntimeError(
            f"cannot write the replay output to {str(out_dir)!r}: {exc.strerror or exc}"
        ) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
