"""Atomic outputs under SIGKILL: a process killed while writing leaves the old output intact and no file
that could be taken for an output. A kill cannot run cleanup code, so the temporary file may remain: it is
hidden, in the target folder, named ``.NAME.XXXXXXXX.part`` (never ending in the output's extension)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]{8}\.part$")
OLD = b"the previous output: must survive\n"

# In the child: os.fsync (called by write_bytes_atomic after the data is written, before the rename)
# announces itself and blocks, so the kill lands exactly between writing and renaming.
_CHILD = r"""
import os, sys, time
real_fsync = os.fsync
def slow_fsync(fd):
    sys.stdout.write("WRITING\n"); sys.stdout.flush()
    time.sleep(60)
    real_fsync(fd)
os.fsync = slow_fsync
from cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def _big_bvh(path: Path, repeat: int) -> None:
    """sample_data/walk.bvh with its frames repeated (a few MB)."""
    text = (ROOT / "sample_data" / "walk.bvh").read_text()
    head, motion = text.split("MOTION\n", 1)
    lines = motion.splitlines()
    frames = lines[2:]
    body = "\n".join(frames * repeat)
    path.write_text(f"{head}MOTION\nFrames: {len(frames) * repeat}\n{lines[1]}\n{body}\n")


def _leftovers(folder: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def _kill_at_fsync(argv, folder: Path) -> None:
    p = subprocess.Popen([sys.executable, "-c", _CHILD, *map(str, argv)], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        line = p.stdout.readline()
        assert line == b"WRITING\n", (line, p.stderr.read() if p.poll() is not None else b"")
        p.send_signal(signal.SIGKILL)
        assert p.wait(timeout=30) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.parametrize("out_name,make_input", [
    ("out.bvh", "bvh"), ("out.trc", "trc"), ("out.c3d", "c3d")])
def test_sigkill_between_write_and_rename(tmp_path, out_name, make_input):
    """mocap convert killed after the data is written, before the rename: old file intact, the only other
    file a hidden '.out.EXT.XXXXXXXX.part' that no reader or glob for the extension takes for an output."""
    inp = tmp_path / "in" / f"in.{make_input}"
    inp.parent.mkdir()
    if make_input == "bvh":
        _big_bvh(inp, 2)
    else:
        import numpy as np

        from mocap.io.markers_file import write_markers
        from mocap.markerset import Markers

        rng = np.random.default_rng(0)
        write_markers(inp, Markers(("A", "B"), rng.normal(size=(50, 2, 3)), 100.0), overwrite=True)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / out_name
    out.write_bytes(OLD)
    mtime = out.stat().st_mtime_ns
    _kill_at_fsync(["convert", inp, out, "--force"], out_dir)
    assert out.read_bytes() == OLD and out.stat().st_mtime_ns == mtime
    left = _leftovers(out_dir, {out_name})
    assert len(left) == 1, left
    m = TEMP_NAME.match(left[0])
    assert m and m.group("name") == out_name, left
    ext = out.suffix
    assert not left[0].endswith(ext)
    assert sorted(p.name for p in out_dir.glob(f"*{ext}")) == [out_name]


def test_sigkill_at_random_points(tmp_path):
    """A real kill at several moments of a multi-megabyte `mocap convert`: the output is always either the
    old file or the complete new one, never a partial file."""
    inp = tmp_path / "big.bvh"
    _big_bvh(inp, 15)
    ref = tmp_path / "ref.bvh"
    cmd = [sys.executable, "-m", "cli.main", "convert", str(inp)]
    t = time.perf_counter()
    subprocess.run(cmd + [str(ref)], cwd=ROOT, check=True, capture_output=True, timeout=120)
    full = time.perf_counter() - t
    new = ref.read_bytes()
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "out.bvh"
    outcomes = set()
    for frac in (0.3, 0.6, 0.8, 0.9, 0.97):
        out.write_bytes(OLD)
        p = subprocess.Popen(cmd + [str(out), "--force"], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        time.sleep(full * frac)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=60)
        data = out.read_bytes()
        assert data in (OLD, new), (frac, len(data))
        outcomes.add("old" if data == OLD else "new")
        for name in _leftovers(out_dir, {"out.bvh"}):
            assert TEMP_NAME.match(name), name
            (out_dir / name).unlink()
    assert "old" in outcomes


def test_failed_write_leaves_nothing(tmp_path):
    """An exception during the write (disk full, simulated) removes the temporary file."""
    from unittest import mock

    from mocap.errors import MocapError
    from mocap.io.atomic import write_bytes_atomic

    out = tmp_path / "x.bvh"
    out.write_bytes(OLD)
    with mock.patch("mocap.io.atomic.os.fsync", side_effect=OSError(28, "No space left on device")):
        with pytest.raises(MocapError, match=r"x\.bvh: cannot write \(No space left on device\)"):
            write_bytes_atomic(out, b"new" * 1000)
    assert out.read_bytes() == OLD
    assert _leftovers(tmp_path, {"x.bvh"}) == []


def test_unwritable_folder_is_one_line(tmp_path, capsys):
    """An output whose folder is a file: exit 1, one line naming the output, no traceback."""
    from cli.main import main

    inp = tmp_path / "in.bvh"
    _big_bvh(inp, 1)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["convert", str(inp), str(blocker / "out.bvh")])
    err = capsys.readouterr().err
    assert rc == 1 and len(err.splitlines()) == 1 and "out.bvh" in err and "internal error" not in err, err
