"""``mocap edit``: every operation from the command line, scripts, Euler continuity of the outputs, and
one-line errors with their exit codes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_bvh_files
from test_edit_support import random_motion

from cli.main import main
from mocap.edit.ops import OPS
from mocap.io.bvh import read_bvh, write_bvh

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "walk.bvh"

OP_ARGS = {
    "cut": ["--start", "10", "--end", "2s"],
    "copy": ["--start", "10", "--end", "50", "--at", "100", "--blend", "5"],
    "paste": ["--clip", "{take}", "--clip-end", "60", "--replace", "30:1s", "--blend", "6"],
    "concat": ["{take}", "--blend", "0.2s"],
    "loop": ["--blend", "0.3s"],
    "speed": ["--factor", "1.5"],
    "resample": ["--fps", "24", "--method", "slerp"],
    "timewarp": ["--key", "1s=2s", "--key", "3s=3.5s"],
    "reverse": [],
    "rotate": ["--angle", "90", "--pivot", "root"],
    "translate": ["--offset", "1,0,0"],
    "scale": ["--factor", "1.2", "--pivot", "root"],
    "mirror": ["--pair", "LeftHand=RightHand"],
    "warp": ["--rotation", "1s:Hips=0,0,30", "--position", "60:Hips=0,90,5", "--pose", "2s={take}@10",
             "--window", "0.5s"],
    "filter": ["--cutoff", "6", "--joints", "Hips,Spine"],
}


def run(*args):
    return subprocess.run([sys.executable, "-m", "cli.main", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT)


def _euler_jumps(path: Path) -> float:
    """Largest frame-to-frame change of any rotation channel of a BVH file, in degrees."""
    text = path.read_text().split("Frame Time:")[1].split("\n", 1)[1]
    values = np.loadtxt(text.splitlines(), ndmin=2)
    header = path.read_text().split("MOTION")[0]
    channels = [c for line in header.splitlines() if "CHANNELS" in line for c in line.split()[2:]]
    rot = [i for i, c in enumerate(channels) if c.endswith("rotation")]
    return float(np.abs(np.diff(values[:, rot], axis=0)).max()) if values.shape[0] > 1 else 0.0


def test_every_operation_has_a_cli_case():
    assert set(OP_ARGS) == set(OPS)


@pytest.mark.parametrize("op", sorted(OP_ARGS))
def test_each_operation_writes_a_continuous_bvh(op, tmp_path, capsys):
    take = tmp_path / "take.bvh"
    take.write_bytes(SAMPLE.read_bytes())
    out = tmp_path / f"{op}.bvh"
    args = [a.format(take=take) for a in OP_ARGS[op]]
    assert main(["edit", op, str(take), "-o", str(out), *args]) == 0, capsys.readouterr().err
    assert "wrote" in capsys.readouterr().err
    m = read_bvh(out)
    assert m.n_frames > 1 and m.skeleton.names == read_bvh(take).skeleton.names
    assert _euler_jumps(out) <= 180.0
    assert take.read_bytes() == SAMPLE.read_bytes()  # the input is never modified


def test_outputs_have_no_euler_jump_over_180_degrees_on_real_takes(tmp_path):
    files = shared_bvh_files()
    if not files:
        pytest.skip("real takes ../shared/data/bvh/*.bvh are absent")
    for f in files:
        for op, args in [("mirror", []), ("rotate", ["--angle", "135"]), ("filter", ["--cutoff", "5"]),
                         ("speed", ["--factor", "0.7"]), ("loop", ["--blend", "10"]),
                         ("concat", [str(f), "--blend", "10"]), ("reverse", [])]:
            out = tmp_path / f"{f.stem}-{op}.bvh"
            assert main(["edit", op, str(f), "-o", str(out), *args]) == 0
            assert _euler_jumps(out) <= 180.0, (f.name, op)


def test_script_applies_operations_in_order(tmp_path):
    take = tmp_path / "take.bvh"
    take.write_bytes(SAMPLE.read_bytes())
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "b.bvh").write_bytes(SAMPLE.read_bytes())
    script = tmp_path / "edits.toml"
    script.write_text("""
[[op]]
name = "cut"
start = 0
end = "2s"

[[op]]
name = "concat"
clips = ["clips/b.bvh"]
blend = 10

[[op]]
name = "filter"
method = "butterworth"
cutoff = 8.0
channels = "rotations"

[[op]]
name = "rotate"
angle = 90
pivot = [0, 0, 0]

[[op]]
name = "timewarp"
key = ["60=90"]

[[op]]
name = "mirror"
""")
    out = tmp_path / "out.bvh"
    assert main(["edit", str(take), "-o", str(out), "--script", str(script)]) == 0
    m = read_bvh(out)
    assert m.n_frames == 121 + 241 - 1 - 10 + 30
    # the same steps through the library
    from mocap import edit

    ref = read_bvh(take)
    ref = edit.concat(edit.cut(ref, 0, 120), read_bvh(take), blend=10)
    ref = edit.rotate(edit.butterworth(ref, 8.0, channels="rotations"), 90, pivot=[0, 0, 0])
    ref = edit.mirror(edit.timewarp(ref, [(60, 90)]))
    assert np.abs(ref.world_positions() - m.world_positions()).max() < 1e-6


@pytest.mark.parametrize("script,needle", [
    ('[[op]]\nname = "cut"\nstrat = 5\n', "op 1 (cut): unknown option 'strat'; allowed: end, start"),
    ('[[op]]\nname = "explode"\n', "op 1: name must be one of cut, copy"),
    ('[[op]]\nname = "cut"\nend = 2.5\n', "op 1 (cut): --end must be whole frames (120) or seconds"),
    ('[[op]]\nname = "speed"\nfactor = 0\n', "op 1 (speed): --factor must be a positive number"),
    ('[[op]]\nname = "filter"\ncutoff = 400\n', "op 1 (filter): --cutoff must be a frequency in Hz"),
    ("[op\n", "not a valid TOML file"),
    ('title = "x"\n', "unknown top-level key 'title'"),
])
def test_script_errors_name_the_script_and_the_operation(tmp_path, script, needle):
    s = tmp_path / "edits.toml"
    s.write_text(script)
    r = run("edit", SAMPLE, "-o", tmp_path / "o.bvh", "--script", s)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "edits.toml" in lines[0], r.stderr
    assert not (tmp_path / "o.bvh").exists()


def test_script_may_not_overwrite_a_file_it_reads(tmp_path):
    take = tmp_path / "take.bvh"
    take.write_bytes(SAMPLE.read_bytes())
    clip = tmp_path / "clip.bvh"
    clip.write_bytes(SAMPLE.read_bytes())
    script = tmp_path / "edits.toml"
    script.write_text('[[op]]\nname = "concat"\nclips = ["clip.bvh"]\n')
    r = run("edit", take, "-o", clip, "--script", script, "--force")
    assert r.returncode == 2 and "same file as the input" in r.stderr
    assert clip.read_bytes() == SAMPLE.read_bytes()


@pytest.mark.parametrize("args,code,needle", [
    (["edit", "cut", "{w}", "-o", "{o}", "--end", "900"], 2, "--end must be a frame in 0..240 (0..4s), got"),
    (["edit", "cut", "{w}", "-o", "{o}", "--start", "9s"], 2, "--start must be a frame in 0..240"),
    (["edit", "cut", "{w}", "-o", "{o}", "--start", "abc"], 2, "--start must be frames (120) or seconds"),
    (["edit", "speed", "{w}", "-o", "{o}", "--factor", "0"], 2, "--factor must be a positive number"),
    (["edit", "speed", "{w}", "-o", "{o}", "--factor", "-1"], 2, "--factor must be a positive number"),
    (["edit", "speed", "{w}", "-o", "{o}"], 2, "--factor is required"),
    (["edit", "paste", "{w}", "-o", "{o}", "--clip", "{w}", "--clip-start", "999", "--at", "5"], 2,
     "--clip-start must be a frame in 0..240"),
    (["edit", "speed", "{w}", "2", "-o", "{o}", "--method", "slerp"], 2,
     "--method and --no-lowpass apply only with --fps"),
    (["edit", "speed", "{w}", "1e308", "-o", "{o}"], 2, "--factor 1e+308 gives a frame rate of inf fps"),
    (["edit", "speed", "{w}", "2", "-o", "{o}", "--fps", "fast"], 2,
     "--fps must be a frame rate in frames per second, or same, not 'fast'"),
    (["edit", "resample", "{w}", "-o", "{o}", "--fps", "0"], 2, "--fps must be a positive frame rate"),
    (["edit", "filter", "{w}", "-o", "{o}", "--cutoff", "31"], 2,
     "--cutoff must be a frequency in Hz between 0 and 30 (the Nyquist frequency, half of 60 fps)"),
    (["edit", "filter", "{w}", "-o", "{o}"], 2, "--cutoff is required"),
    (["edit", "filter", "{w}", "-o", "{o}", "--method", "kalman"], 2, "--method must be one of butterworth"),
    (["edit", "concat", "{w}", "{other}", "-o", "{o}"], 1, "does not share the motion's skeleton"),
    (["edit", "paste", "{w}", "--clip", "{slow}", "--at", "5", "-o", "{o}"], 1, "resample one of them first"),
    (["edit", "loop", "{w}", "-o", "{o}", "--blend", "500"], 2, "--blend must be a whole number of frames"),
    (["edit", "mirror", "{w}", "-o", "{o}", "--normal", "0,0,1"], 2, "--normal must be horizontal"),
    (["edit", "rotate", "{w}", "-o", "{o}", "--angle", "x"], 2, "--angle must be a number"),
    (["edit", "translate", "{w}", "-o", "{o}", "--offset", "1,2"], 2, "--offset must be three numbers x,y,z"),
    (["edit", "warp", "{w}", "-o", "{o}", "--rotation", "10:Tail=1,2,3"], 2, "no joint named 'Tail'"),
    (["edit", "warp", "{w}", "-o", "{o}", "--rotation", "10:Hips=1,2"], 2, "has 3 rotation channels"),
    (["edit", "timewarp", "{w}", "-o", "{o}", "--key", "2s"], 2, "--key must be SOURCE=TARGET"),
    (["edit", "cut", "{w}", "-o", "{w}", "--force"], 2, "same file as the input"),
    (["edit", "frobnicate", "-o", "{o}"], 2, "must be an operation (cut, copy, paste"),
    (["edit", "cut", "missing.bvh", "-o", "{o}"], 1, "cannot read"),
    (["edit", "cut", "{w}", "-o", "{o}", "--bogus"], 2, "unrecognized arguments: --bogus"),
])
def test_errors_are_one_line_with_exit_codes(args, code, needle, tmp_path):
    w = tmp_path / "walk.bvh"
    w.write_bytes(SAMPLE.read_bytes())
    other = tmp_path / "other.bvh"
    write_bvh(random_motion(1, 30), other)
    slow = tmp_path / "slow.bvh"
    m = read_bvh(w)
    write_bvh(m.replace(frame_time=2 * m.frame_time), slow)
    o = tmp_path / "o.bvh"
    r = run(*[a.format(w=w, o=o, other=other, slow=slow) for a in args])
    assert r.returncode == code, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not o.exists()
    assert w.read_bytes() == SAMPLE.read_bytes()


def test_existing_output_is_kept_unless_force(tmp_path, capsys):
    out = tmp_path / "o.bvh"
    out.write_text("keep me")
    assert main(["edit", "reverse", str(SAMPLE), "-o", str(out)]) == 1
    assert "already exists" in capsys.readouterr().err and out.read_text() == "keep me"
    assert main(["edit", "reverse", str(SAMPLE), "-o", str(out), "--force"]) == 0
    assert read_bvh(out).n_frames == read_bvh(SAMPLE).n_frames


def test_help_lists_operations_and_stays_light():
    r = run("edit", "--help")
    assert r.returncode == 0 and all(op in r.stdout for op in OPS)
    r = run("edit", "filter", "--help")
    assert r.returncode == 0 and "--cutoff" in r.stdout and "--window" in r.stdout
    code = "import sys; from cli.main import build_parser; build_parser(); print('scipy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT).stdout.strip() == "False"


def test_speed_and_resample_take_their_value_positionally(tmp_path):
    from test_bvh_grammar import CANONICAL

    from cli.main import main
    from mocap.io.bvh import read_bvh

    src = tmp_path / "in.bvh"
    src.write_text(CANONICAL)
    a, b = tmp_path / "a.bvh", tmp_path / "b.bvh"
    assert main(["edit", "resample", str(src), "60", "-o", str(a)]) == 0
    assert main(["edit", "resample", str(src), "--fps", "60", "-o", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes() and read_bvh(a).fps == 60
    assert main(["edit", "speed", str(src), "0.5", "-o", str(tmp_path / "c.bvh")]) == 0
    assert main(["edit", "speed", str(src), "0.5", "--factor", "2", "-o", str(tmp_path / "d.bvh")]) == 2


def test_debug_anywhere_on_the_line_shows_the_traceback(tmp_path):
    from mocap.errors import UsageError

    out = tmp_path / "o.bvh"
    assert main(["edit", "cut", str(SAMPLE), "-o", str(out), "--end", "900"]) == 2
    with pytest.raises(UsageError, match="--end must be a frame"):
        main(["edit", "cut", str(SAMPLE), "-o", str(out), "--end", "900", "--debug"])


def test_speed_keeps_the_frames_or_samples_at_a_given_rate(tmp_path):
    from cli.main import main
    from mocap.io.bvh import read_bvh

    src = read_bvh(SAMPLE)
    outs = {k: tmp_path / f"{k}.bvh" for k in ("fast", "back", "same", "at24")}
    assert main(["edit", "speed", str(SAMPLE), "2", "-o", str(outs["fast"])]) == 0
    assert main(["edit", "speed", str(outs["fast"]), "0.5", "-o", str(outs["back"])]) == 0
    assert main(["edit", "speed", str(SAMPLE), "2", "--fps", "same", "-o", str(outs["same"])]) == 0
    assert main(["edit", "speed", str(SAMPLE), "2", "--fps", "24", "-o", str(outs["at24"])]) == 0
    fast = read_bvh(outs["fast"])
    assert fast.n_frames == src.n_frames and fast.fps == pytest.approx(2 * src.fps, rel=1e-6)
    back = read_bvh(outs["back"])  # the frames are the file's own (written with 6 decimals, the sample 4)
    assert back.frame_time == pytest.approx(src.frame_time, rel=1e-6)
    assert np.abs(back.rotations - src.rotations).max() < 1e-9
    same = read_bvh(outs["same"])
    assert same.fps == pytest.approx(src.fps) and same.n_frames == (src.n_frames - 1) // 2 + 1
    assert read_bvh(outs["at24"]).fps == pytest.approx(24, rel=1e-5)
