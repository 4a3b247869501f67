"""Every command and reader on the corpus of broken inputs (tests/data/make_broken.py).

For each broken file: exit code 1 or 2, stderr exactly one line naming the file, no traceback, no output
file created, the input untouched (bytes and mtime), under 10 s. Files that must be accepted (a UTF-8 byte
order mark, Windows line ends) read back the same as the valid file. A header declaring 10^12 frames fails
fast in a subprocess whose peak RSS stays small.
"""

from __future__ import annotations

import importlib.util
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from mocap.errors import MocapError

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_broken", ROOT / "tests" / "data" / "make_broken.py")
mb = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("make_broken", mb)
_spec.loader.exec_module(mb)

CASES = mb.broken_cases()
MAX_SECONDS = 10.0

# Bugs found by this corpus in modules owned elsewhere (see docs/reliability.md): expected failures until
# fixed (not strict: a fix turns them into passes without breaking the run). All fixed so far: a new bug's
# case goes here as (fmt, name): "module: what goes wrong".
KNOWN_BUGS: dict[tuple[str, str], str] = {}


def _ids(cases):
    return [f"{c.fmt}/{c.name}" for c in cases]


def _params(cases):
    return [pytest.param(c, id=f"{c.fmt}/{c.name}",
                         marks=[pytest.mark.xfail(reason=KNOWN_BUGS[(c.fmt, c.name)], strict=False)]
                         if (c.fmt, c.name) in KNOWN_BUGS else []) for c in cases]


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    """The corpus written once per test session: {(fmt, name): path}, plus valid files under 'valid'."""
    root = tmp_path_factory.mktemp("broken")
    paths = {(c.fmt, c.name): p for c, p in mb.write_corpus(root / "corpus")}
    valid = root / "valid"
    valid.mkdir()
    for fmt, data in mb.valid_files().items():
        if fmt == "session":
            (valid / "session").mkdir()
            (valid / "session" / "session.toml").write_bytes(data)
        else:
            (valid / f"valid_{fmt}{mb.EXTENSIONS[fmt]}").write_bytes(data)
    return paths, valid


def _snapshot(path: Path):
    st = path.stat()
    return path.read_bytes(), st.st_mtime_ns


def _listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def _run(argv, capsys):
    capsys.readouterr()
    t = time.perf_counter()
    rc = main([str(a) for a in argv])
    dt = time.perf_counter() - t
    out, err = capsys.readouterr()
    return rc, out, err, dt


def _check_failure(rc, err, dt, path: Path, argv, output: Path | None = None):
    lines = err.splitlines()
    assert rc in (1, 2), (argv, rc, err)
    assert len(lines) == 1, (argv, err)
    assert "Traceback" not in err and "internal error" not in err, (argv, err)
    # A session is named by its folder (or its session.toml); an image by its path or its camera folder.
    folder = [str(path.parent)] if path.name == "session.toml" or path.name.startswith("frame_") else []
    named = [str(path)] + folder + ([str(output)] if output is not None else [])
    assert any(n in lines[0] for n in named), (argv, err)
    assert len(lines[0]) < 600, (argv, err)
    assert dt < MAX_SECONDS, (argv, dt)


def _commands(case, path: Path, out_dir: Path, valid: Path):
    """(argv, output path) of every command that reads a file of this format."""
    f = case.fmt
    if f == "bvh":
        return [(["info", path], None),
                (["convert", path, out_dir / "out.bvh"], out_dir / "out.bvh"),
                (["edit", "reverse", path, "-o", out_dir / "edit.bvh"], out_dir / "edit.bvh")]
    if f in ("trc", "c3d"):
        other = "c3d" if f == "trc" else "trc"
        return [(["info", path], None),
                (["convert", path, out_dir / f"out.{other}"], out_dir / f"out.{other}"),
                (["edit", "filter", path, "-o", out_dir / f"edit.{f}", "--method", "median"],
                 out_dir / f"edit.{f}")]
    if f == "calibration":
        return [(["calibrate", "--check", path], None)]
    if f == "edit_script":
        return [(["edit", valid / "valid_bvh.bvh", "-o", out_dir / "edit.bvh", "--script", path],
                 out_dir / "edit.bvh")]
    return []


def _read(case, path: Path, valid: Path):
    """The reader of a format that has no command of its own (or is read by several)."""
    f = case.fmt
    if f == "bvh":
        from mocap.io.bvh import read_bvh

        return read_bvh(path)
    if f in ("trc", "c3d"):
        from mocap.io.markers_file import read_markers

        return read_markers(path)
    if f == "calibration":
        from mocap.io.calibration_toml import read_calibration

        return read_calibration(path)
    if f == "markerset":
        from mocap.io.markerset_toml import read_markerset

        return read_markerset(path)
    if f == "session":
        from mocap.pipeline.session import load_session

        return load_session(path.parent)
    if f in ("detections", "npz"):
        from mocap.io.detections import read_detections

        return read_detections(path)
    if f == "wand":
        from mocap.calibrate.wand import read_wand

        return read_wand(path, ["cam01", "cam02"])
    if f == "edit_script":
        from mocap.edit.script import load_script

        return load_script(path)
    if f == "image":
        from mocap.reconstruct.blobs import read_image_frames

        return read_image_frames(path.parent.parent, ["cam01"])
    raise AssertionError(f)


def _image_folder(path: Path, tmp: Path) -> Path:
    """DIR/cam01/frame_000000.png holding the case's bytes (as read_image_frames expects)."""
    d = tmp / "frames" / "cam01"
    d.mkdir(parents=True)
    dst = d / ("frame_000000" + path.suffix)
    shutil.copyfile(path, dst)
    return dst


# ------------------------------------------------------------------------------------------- the tests


@pytest.mark.parametrize("case", _params(CASES))
def test_reader(case, corpus, tmp_path):
    """The format's reader: a MocapError naming the file, or (accepted classes) a clean result."""
    paths, valid = corpus
    path = paths[(case.fmt, case.name)]
    if case.fmt == "image":
        path = _image_folder(path, tmp_path)
    before = _snapshot(path)
    t = time.perf_counter()
    try:
        result = _read(case, path, valid)
    except MocapError as e:
        msg = str(e)
        assert case.expect in ("error", "any"), (case.name, msg)
        assert "\n" not in msg and len(msg) < 600, msg
        folder = path.name == "session.toml" or path.name.startswith("frame_")
        assert str(path) in msg or (folder and str(path.parent) in msg), msg
    else:
        assert case.expect in ("ok", "any"), f"{case.fmt}/{case.name} ({case.what}) accepted: {result!r:.300}"
    assert time.perf_counter() - t < MAX_SECONDS
    assert _snapshot(path) == before


_CMD_CASES = [c for c in CASES if c.fmt in ("bvh", "trc", "c3d", "calibration", "edit_script")]


@pytest.mark.parametrize("case", _params(_CMD_CASES))
def test_commands(case, corpus, tmp_path, capsys):
    """mocap info / convert / edit (and calibrate --check): exit 1 or 2, one line naming the file, no
    traceback, no output written, input untouched; accepted classes exit 0 and write their output."""
    paths, valid = corpus
    path = paths[(case.fmt, case.name)]
    before = _snapshot(path)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    for argv, output in _commands(case, path, out_dir, valid):
        rc, out, err, dt = _run(argv, capsys)
        if rc == 0:
            assert case.expect in ("ok", "any"), (argv, case.what, out[:300], err)
            assert "Traceback" not in err
            if output is not None:
                assert output.exists()
                output.unlink()
        else:
            assert case.expect in ("error", "any"), (argv, case.what, err)
            _check_failure(rc, err, dt, path, argv, output)
        assert _listing(out_dir) == set(), (argv, _listing(out_dir))
        assert _snapshot(path) == before, argv


_ACCEPTED = [c for c in CASES if c.expect == "ok" and c.name.split(".")[0] in ("bom", "crlf", "bom_crlf",
                                                                                "cr_only", "mixed_case_tabs")]


@pytest.mark.parametrize("case", _params(_ACCEPTED))
def test_accepted_reads_like_valid(case, corpus):
    """A byte order mark, CRLF / CR line ends, lower-case keywords: the same content as the valid file."""
    paths, valid = corpus
    path = paths[(case.fmt, case.name)]
    ref = valid / "session" / "session.toml" if case.fmt == "session" else \
        valid / f"valid_{case.fmt}{mb.EXTENSIONS[case.fmt]}"
    a, b = _read(case, path, valid), _read(case, ref, valid)
    if case.fmt == "bvh":
        assert a.skeleton.names == b.skeleton.names
        np.testing.assert_array_equal(a.rotations, b.rotations)
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.frame_time == b.frame_time
    elif case.fmt == "trc":
        assert a.names == b.names
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.rate == b.rate
    elif case.fmt == "calibration":
        assert a[0].names == b[0].names and a[1] == b[1]
        np.testing.assert_array_equal(a[0].K, b[0].K)
        np.testing.assert_array_equal(a[0].tvec, b[0].tvec)
    elif case.fmt == "markerset":
        assert a.names == b.names and a.joints == b.joints
        np.testing.assert_array_equal(a.offsets, b.offsets)
    elif case.fmt == "session":
        assert a.data == b.data
    elif case.fmt == "wand":
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    elif case.fmt == "edit_script":
        assert a == b
    elif case.fmt == "detections":
        assert a.camera_names == b.camera_names and a.label_names == b.label_names
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.label, b.label)
    else:
        raise AssertionError(case.fmt)


def test_existing_output_kept(corpus, tmp_path, capsys):
    """A failing convert leaves an existing output alone (with --force too: it fails before writing)."""
    paths, _ = corpus
    out = tmp_path / "out.bvh"
    out.write_bytes(b"old contents\n")
    before = _snapshot(out)
    for name in ("truncated_50.bvh", "motion_nan.bvh", "frames_huge.bvh"):
        rc, _, err, _ = _run(["convert", paths[("bvh", name)], out, "--force"], capsys)
        assert rc == 1 and len(err.splitlines()) == 1, err
        assert _snapshot(out) == before
    assert _listing(tmp_path) == {"out.bvh"}


# ---------------------------------------------------------------------------- lying headers: memory


# Peak RSS of this process image: VmHWM of /proc/self/status (kB), not getrusage's ru_maxrss, which Linux
# carries over an exec from the (v)forked parent: under a long pytest run it reads the parent's peak.
_PEAK_KB = r"""
def _peak_kb():
    import resource
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
"""

_RSS_SCRIPT = _PEAK_KB + r"""
import sys, time
sys.argv = ["mocap"] + sys.argv[1:]
from cli.main import main
t = time.perf_counter()
rc = main(sys.argv[1:])
dt = time.perf_counter() - t
print(f"RESULT {rc} {_peak_kb()} {dt}", file=sys.stderr)
"""

_BASE_SCRIPT = _PEAK_KB + r"""
import sys
from cli.main import build_parser
import mocap.io.bvh, mocap.io.trc, mocap.io.c3d, mocap.io.markers_file
print(f"RESULT 0 {_peak_kb()} 0", file=sys.stderr)
"""


def _rss_run(script, args):
    p = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True, text=True,
                       cwd=ROOT, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    res = [ln for ln in p.stderr.splitlines() if ln.startswith("RESULT ")]
    assert res, p.stderr
    other = [ln for ln in p.stderr.splitlines() if not ln.startswith("RESULT ")]
    rc, kb, dt = res[-1].split()[1:]
    return int(rc), int(kb) / 1024, float(dt), other


@pytest.fixture(scope="module")
def base_rss_mb():
    """Peak RSS of an interpreter with the command line and the readers imported (MB)."""
    return _rss_run(_BASE_SCRIPT, [])[1]


@pytest.mark.parametrize("fmt,name", [("bvh", "frames_huge.bvh"), ("trc", "frames_huge.trc"),
                                      ("trc", "markers_huge.trc"), ("c3d", "long_frames_huge.c3d"),
                                      ("c3d", "header_last_frame.c3d")])
def test_lying_header_memory(fmt, name, corpus, base_rss_mb):
    """A header declaring 10^12 frames (or markers) fails in well under a second without allocating: the
    command's peak RSS stays within 150 MB of the interpreter with the readers imported."""
    paths, _ = corpus
    path = paths[(fmt, name)]
    rc, peak_mb, dt, err = _rss_run(_RSS_SCRIPT, ["info", path])
    assert rc == 1 and len(err) == 1 and str(path) in err[0], err
    assert peak_mb < 300 and peak_mb - base_rss_mb < 150, (peak_mb, base_rss_mb)
    assert dt < 2.0


def test_smoke_subprocess(corpus):
    """The installed entry point (a real process): exit 1, one line on stderr, nothing on stdout."""
    paths, _ = corpus
    for key in (("bvh", "junk.bvh"), ("c3d", "param_junk.c3d"), ("trc", "non_utf8.trc")):
        p = subprocess.run([sys.executable, "-m", "cli.main", "info", str(paths[key])], capture_output=True,
                           text=True, cwd=ROOT, timeout=60)
        assert p.returncode == 1, p
        assert p.stdout == "" and len(p.stderr.splitlines()) == 1 and str(paths[key]) in p.stderr, p.stderr
        assert "Traceback" not in p.stderr


def test_junk_is_escaped_in_messages(corpus, capsys):
    """Found text is quoted with escapes and truncated: no raw control bytes or replacement characters."""
    paths, _ = corpus
    for key in (("bvh", "junk.bvh"), ("bvh", "junk_with_header.bvh"), ("bvh", "junk_in_motion.bvh"),
                ("trc", "junk.trc"), ("bvh", "junk_nul.bvh")):
        rc, _, err, _ = _run(["info", paths[key]], capsys)
        assert rc == 1
        line = err.splitlines()[0]
        assert line.isprintable() and "\ufffd" not in line, line
        assert len(line) - len(str(paths[key])) < 260, line


def test_resource_module_available():
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss > 0


# ------------------------------------------------------------------------------- the stage commands

def _stage_commands(case, path: Path, out_dir: Path, valid: Path):
    """(argv, output) of the stage commands that read this format (the other inputs valid)."""
    v = {f: valid / f"valid_{f}{mb.EXTENSIONS[f]}" for f in mb.EXTENSIONS if f != "session"}
    trc_out, bvh_out = out_dir / "out.trc", out_dir / "out.bvh"
    f = case.fmt
    if f in ("detections", "npz"):
        return [(["reconstruct", path, "--calibration", v["calibration"], "--fps", "120", "-o", trc_out],
                 trc_out)]
    if f == "calibration":
        return [(["reconstruct", v["detections"], "--calibration", path, "--fps", "120", "-o", trc_out],
                 trc_out)]
    if f == "markerset":
        return [(["solve", v["trc"], "--skeleton", v["bvh"], "--markerset", path, "-o", bvh_out], bvh_out)]
    if f in ("trc", "c3d"):
        return [(["solve", path, "--skeleton", v["bvh"], "--markerset", v["markerset"], "-o", bvh_out],
                 bvh_out)]
    if f == "bvh":
        return [(["solve", v["trc"], "--skeleton", path, "--markerset", v["markerset"], "-o", bvh_out],
                 bvh_out)]
    if f == "session":
        return [(["run", path.parent], None), (["reconstruct", path.parent, "-o", trc_out], trc_out),
                (["calibrate", path.parent, "-o", out_dir / "cal.toml"], out_dir / "cal.toml")]
    if f == "image":
        return [(["reconstruct", "--images", path.parent.parent, "--calibration", v["calibration"], "--fps",
                  "120", "-o", trc_out], trc_out)]
    return []


# Every error case of the inputs the stages read, and a sample of the BVH / marker file cases (the
# commands above cover those in full).
_STAGE_CASES = [c for c in CASES if c.expect == "error" and (
    c.fmt in ("detections", "npz", "calibration", "markerset", "session", "image")
    or (c.fmt in ("bvh", "trc", "c3d") and CASES.index(c) % 4 == 0))]
STAGE_KNOWN_BUGS: dict[tuple[str, str], str] = {}


@pytest.mark.parametrize("case", [pytest.param(c, id=f"{c.fmt}/{c.name}", marks=[pytest.mark.xfail(
    reason=(KNOWN_BUGS | STAGE_KNOWN_BUGS)[(c.fmt, c.name)], strict=False)] if (c.fmt, c.name) in
    (KNOWN_BUGS | STAGE_KNOWN_BUGS) else []) for c in _STAGE_CASES])
def test_stage_commands(case, corpus, tmp_path, capsys):
    """mocap reconstruct / solve / run / calibrate with one broken input: exit 1 or 2, one line naming
    the file, nothing written, the input untouched."""
    paths, valid = corpus
    path = paths[(case.fmt, case.name)]
    if case.fmt == "image":
        path = _image_folder(path, tmp_path)
    before = _snapshot(path)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    listing = _listing(path.parent)
    for argv, output in _stage_commands(case, path, out_dir, valid):
        rc, out, err, dt = _run(argv, capsys)
        _check_failure(rc, err, dt, path, argv, output)
        assert _listing(out_dir) == set(), (argv, _listing(out_dir))
        assert _snapshot(path) == before, argv
        if case.fmt == "session":
            assert _listing(path.parent) == listing, argv  # no output/ folder made in the session


def test_reconstruct_lying_frame_index(corpus, tmp_path, capsys):
    paths, valid = corpus
    path = paths[("detections", "frame_huge.csv")]
    out = tmp_path / "out.trc"
    rc, _, err, dt = _run(["reconstruct", path, "--calibration", valid / "valid_calibration.toml", "--fps",
                           "120", "-o", out], capsys)
    _check_failure(rc, err, dt, path, ["reconstruct"], out)
    assert not out.exists()


@pytest.mark.parametrize("argv_kind", ["missing", "folder", "same_file", "bad_extension", "markers_to_bvh",
                                       "output_is_folder"])
def test_path_problems(argv_kind, corpus, tmp_path, capsys):
    """Missing inputs, folders, the output being the input, unknown extensions: one line, exit 1 or 2."""
    _, valid = corpus
    bvh = tmp_path / "in.bvh"
    bvh.write_bytes((valid / "valid_bvh.bvh").read_bytes())
    trc = tmp_path / "in.trc"
    trc.write_bytes((valid / "valid_trc.trc").read_bytes())
    folder = tmp_path / "dir.bvh"
    folder.mkdir()
    argv = {"missing": ["info", tmp_path / "missing.bvh"],
            "folder": ["info", folder],
            "same_file": ["convert", bvh, bvh, "--force"],
            "bad_extension": ["convert", trc, tmp_path / "out.xyz"],
            "markers_to_bvh": ["convert", trc, tmp_path / "out.bvh"],
            "output_is_folder": ["convert", bvh, folder, "--force"]}[argv_kind]
    before = {p.name: _snapshot(p) for p in (bvh, trc)}
    rc, out, err, _ = _run(argv, capsys)
    assert rc in (1, 2) and len(err.splitlines()) == 1 and "internal error" not in err, err
    assert {p.name: _snapshot(p) for p in (bvh, trc)} == before
    assert _listing(tmp_path) == {"in.bvh", "in.trc", "dir.bvh"}


# ------------------------------------------------------------------- the fixed bugs: their exact messages


def test_wand_messages_name_the_line(tmp_path):
    """read_wand (read_wand_csv): a BOM accepted; NaN / inf pixels, negative or 64-bit-overflowing frames,
    bytes that are not UTF-8 refused naming the file and the line; a junk header quoted short."""
    from mocap.calibrate.wand import read_wand

    good = mb.WAND
    p = tmp_path / "w.csv"
    p.write_bytes(b"\xef\xbb\xbf" + good.replace(b"\n", b"\r\n"))
    ref = tmp_path / "ref.csv"
    ref.write_bytes(good)
    for a, b in zip(read_wand(p, ["cam01", "cam02"]), read_wand(ref, ["cam01", "cam02"]), strict=True):
        np.testing.assert_array_equal(a, b)
    cases = [(good.replace(b"1221.7009", b"nan"), "line 2: x, y: expected finite pixel coordinates"),
             (good.replace(b"445.7919", b"-inf"), "line 2: x, y: expected finite pixel coordinates"),
             (good.replace(b"1,cam02", b"-1,cam02"), "line 5: frame: expected a whole number >= 0"),
             (good.replace(b"1,cam02", b"99999999999999999999,cam02"),
              "line 5: frame: '99999999999999999999' is beyond the 64-bit range"),
             (good.replace(b"300.5", b"30\xff.5"), "line 5: x: expected a number, found '30\\xff.5'"),
             (good.replace(b"cam02", b"cam\xe902"), "line 5: unknown camera 'cam\\xe902'"),
             (b"\x00" * 1024 + b"\n" + good, "line 1: header '\\x00\\x00")]
    for data, needle in cases:
        p.write_bytes(data)
        with pytest.raises(MocapError) as e:
            read_wand(p, ["cam01", "cam02"])
        msg = str(e.value)
        assert msg.startswith(f"{p}: {needle}"), msg
        assert msg.isprintable() and len(msg) - len(str(p)) < 260, msg


def test_edit_script_not_utf8_is_a_format_error(tmp_path, capsys):
    """A script that is not UTF-8: exit 1 (a bad file, not a bad command line), the file and the line of
    the byte; a byte order mark is accepted."""
    from mocap.edit.script import load_script
    from mocap.errors import FormatError

    p = tmp_path / "s.toml"
    p.write_bytes(mb.EDIT_SCRIPT.replace(b'"cut"', b'"c\xffut"'))
    with pytest.raises(FormatError, match=r"s\.toml:\d+: not UTF-8 text \(byte \d+: '\\xff") as e:
        load_script(p)
    assert e.value.line == mb.EDIT_SCRIPT[:mb.EDIT_SCRIPT.index(b'"cut"')].count(b"\n") + 1
    bvh = tmp_path / "in.bvh"
    bvh.write_bytes(mb.BVH)
    rc, _, err, _ = _run(["edit", bvh, "-o", tmp_path / "o.bvh", "--script", p], capsys)
    assert rc == 1 and len(err.splitlines()) == 1 and str(p) in err, err
    p.write_bytes(b"\xef\xbb\xbf" + mb.EDIT_SCRIPT)
    (tmp_path / "plain.toml").write_bytes(mb.EDIT_SCRIPT)
    assert load_script(p) == load_script(tmp_path / "plain.toml")


def test_calibration_size_bounded(tmp_path):
    from mocap.errors import FormatError
    from mocap.io.calibration_toml import read_calibration

    p = tmp_path / "c.toml"
    for size in (b"99999999999999999999", b"1000001"):
        p.write_bytes(mb.CALIBRATION.replace(b"size = [", b"size = [" + size + b", 480] #", 1))
        with pytest.raises(FormatError, match=r"c\.toml:\d+: \[cam_0\] size: expected at most 1000000 pixels "
                                              r"a side, found \[" + size.decode()):
            read_calibration(p)
