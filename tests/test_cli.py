"""The command line: version, help, info, convert, exit codes and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_bvh_grammar import CANONICAL

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "cli.main", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT)


@pytest.fixture
def bvh(tmp_path):
    p = tmp_path / "take.bvh"
    p.write_text(CANONICAL)
    return p


def test_version_and_help():
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith("mocap 0.")
    r = run("--help")
    assert r.returncode == 0 and "info" in r.stdout and "convert" in r.stdout


def test_info_text_and_json(bvh, capsys):
    assert main(["info", str(bvh)]) == 0
    out = capsys.readouterr().out
    assert "6 (1 root: Hips)" in out and "18 degrees of freedom" in out and "30.00003 fps" in out
    assert main(["info", "--json", str(bvh)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["joints"] == 6 and info["frames"] == 3 and info["channels"] == 18
    assert info["frame_time_s"] == 0.0333333
    assert info["fps"] == pytest.approx(30.00003)
    assert info["extent_m"]["size"][2] > 0.3  # metres, Z-up: the figure is about 0.4 m tall


def test_convert_and_force(bvh, tmp_path, capsys):
    out = tmp_path / "out.bvh"
    assert main(["convert", str(bvh), str(out), "--order", "xyz", "--up", "z", "--scale", "10"]) == 0
    text = out.read_text()
    assert "CHANNELS 3 Xrotation Yrotation Zrotation" in text
    before = bvh.read_bytes()
    assert main(["convert", str(bvh), str(out)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["convert", str(bvh), str(out), "--force"]) == 0
    assert bvh.read_bytes() == before  # input untouched


@pytest.mark.parametrize(
    "args,code,needle",
    [
        (["info"], 2, "required"),
        (["info", "missing.bvh"], 1, "cannot read"),
        (["convert", "{bvh}", "{tmp}/o.bvh", "--order", "XXY"], 2, "--order"),
        (["convert", "{bvh}", "{tmp}/o.bvh", "--precision", "20"], 2, "--precision"),
        (["convert", "{bvh}", "{tmp}/o.bvh", "--up", "x"], 2, "invalid choice"),
        (["convert", "{bvh}", "{bvh}", "--force"], 2, "same file"),
        (["frobnicate"], 2, "invalid choice"),
        (["info", "{bad}"], 1, "bad.bvh:48: expected a number"),
        (["convert", "{bad}", "{tmp}/o.bvh"], 1, "bad.bvh:48"),
    ],
)
def test_errors_are_one_line_with_exit_codes(args, code, needle, bvh, tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text(CANONICAL.replace("-170.0", "x"))
    args = [a.format(bvh=bvh, tmp=tmp_path, bad=bad) for a in args]
    r = run(*args)
    assert r.returncode == code, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o.bvh").exists()


def test_debug_shows_traceback(tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\n")
    r = run("--debug", "info", bad)
    assert r.returncode != 0 and "Traceback" in r.stderr


def test_console_script_start_up_does_not_import_jax():
    code = "import sys; from cli.main import build_parser; build_parser(); print('jax' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.stdout.strip() == "False"


def test_info_on_a_take_without_frames(tmp_path, capsys):
    p = tmp_path / "rest.bvh"
    p.write_text(CANONICAL.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.01\n")
    assert main(["info", "--json", str(p)]) == 0
    info = json.loads(capsys.readouterr().out)  # valid JSON: no NaN
    assert info["frames"] == 0 and info["extent_m"] is None
    assert main(["info", str(p)]) == 0
