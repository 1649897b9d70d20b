"""Atomic file writes: a reader sees the old file or the whole new one, never a half-written file.

The content goes to a temporary file in the destination's folder, is flushed to disk, and replaces the destination
with ``os.replace`` (atomic on POSIX and Windows within one file system). A failed write leaves the destination as
it was and removes the temporary file.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO


@contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open a binary file that replaces ``path`` when the block ends without an exception.

    Parent folders are created. Usage::

        with atomic_write(run_dir / "policy.pt") as file:
            torch.save(data, file)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
