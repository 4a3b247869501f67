"""The run cache: content hashes of files and folders, stage keys, and the manifest of what each stage made.

A stage's key is the SHA-256 of its name, its settings (canonical JSON), the content hash of every input
file (a folder: every file under it, with its relative path) and the code version (the package version and
the hash of the stage's source files). The manifest (``SESSION/output/.cache/manifest.json``) records per
stage the key it ran with and the content hash of every output it wrote; a stage is up to date when its
key is unchanged and its outputs are still those bytes. File hashes are remembered by (size, mtime) so a
rerun on an unchanged session reads no big file again.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

__all__ = ["FileHasher", "stage_key", "code_version", "Manifest"]

_CHUNK = 1 << 20


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


class FileHasher:
    """Content hashes, memoised by (path, size, mtime_ns) across runs through ``memo`` (a JSON dict)."""

    def __init__(self, memo: dict | None = None):
        self.memo: dict = dict(memo or {})
        self.used: dict = {}

    def file(self, path: Path) -> str:
        path = Path(path)
        st = path.stat()
        k = str(path.resolve())
        hit = self.memo.get(k)
        if hit and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
            digest = hit[2]
        else:
            digest = _sha256_file(path)
        self.used[k] = [st.st_size, st.st_mtime_ns, digest]
        return digest

    def path(self, path: Path) -> str:
        """A file's hash, or a folder's: the hash of (relative path, file hash) of every file under it
        (sorted; hidden files and folders skipped)."""
        path = Path(path)
        if path.is_file():
            return self.file(path)
        h = hashlib.sha256(b"folder\0")
        for root, dirs, files in os.walk(path):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            for name in sorted(files):
                if name.startswith("."):
                    continue
                p = Path(root) / name
                h.update(p.relative_to(path).as_posix().encode() + b"\0" + self.file(p).encode() + b"\0")
        return h.hexdigest()


def code_version(packages: tuple[str, ...]) -> str:
    """The package version and the hash of the ``.py`` files of ``packages`` (module paths under mocap/
    or cli/, e.g. ``"mocap/solve"`` or ``"mocap/io/bvh.py"``)."""
    from mocap import __version__

    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256(__version__.encode())
    for pkg in packages:
        p = root / pkg
        files = [p] if p.is_file() else sorted(p.rglob("*.py")) if p.is_dir() else []
        for f in files:
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def stage_key(name: str, settings: dict, input_hashes: dict[str, str], code: str) -> str:
    blob = json.dumps({"stage": name, "settings": settings, "inputs": input_hashes, "code": code},
                      sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


class Manifest:
    """``{"stages": {name: {"key", "outputs": {relpath: hash}, "report", "timings", "seconds",
    "finished"}}, "files": {abs path: [size, mtime_ns, hash]}}`` in ``path``, written atomically."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.data = {"stages": {}, "files": {}}
        if self.path.is_file():
            try:
                data = json.loads(self.path.read_text(encoding="utf-8"))
                if isinstance(data, dict) and isinstance(data.get("stages"), dict):
                    self.data = {"stages": data["stages"], "files": data.get("files") or {}}
            except (OSError, ValueError):  # a damaged cache only costs a rerun
                pass

    def stage(self, name: str) -> dict | None:
        return self.data["stages"].get(name)

    def set_stage(self, name: str, entry: dict | None) -> None:
        if entry is None:
            self.data["stages"].pop(name, None)
        else:
            self.data["stages"][name] = entry

    def save(self, files: dict | None = None) -> None:
        from mocap.io.atomic import write_bytes_atomic

        if files is not None:
            self.data["files"] = files
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(self.path, json.dumps(self.data, indent=1, sort_keys=True).encode())
