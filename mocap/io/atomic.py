"""Atomic file output: write to a temporary file in the target folder, then rename it into place.

A failure or a kill mid-write leaves the previous file (if any) untouched and no partial file behind.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from mocap.errors import MocapError

__all__ = ["write_bytes_atomic", "check_output_path"]


def check_output_path(path: str | os.PathLike, *, overwrite: bool) -> Path:
    """The output path, after checking its folder exists and that it may be (over)written."""
    path = Path(path)
    if path.is_dir():
        raise MocapError(f"{path}: is a folder, expected a file name")
    if not path.parent.exists():
        raise MocapError(f"{path}: folder {path.parent} does not exist")
    if path.exists() and not overwrite:
        raise MocapError(f"{path}: already exists (use --force to overwrite)")
    return path


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, overwrite: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename). Returns the path. An OSError
    (disk full, read-only folder) is a `MocapError` naming the path; the temporary file is removed."""
    path = check_output_path(path, overwrite=overwrite)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as e:  # a read-only folder, a parent that is a file, no space for the inode
        raise MocapError(f"{path}: cannot write ({e.strerror or e})") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError):  # disk full, quota, I/O error: one line naming the file, exit 1
            raise MocapError(f"{path}: cannot write ({e.strerror or e}); the previous file, if any, is "
                             "unchanged") from None
        raise
    return path
