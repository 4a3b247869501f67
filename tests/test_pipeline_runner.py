"""`mocap run`'s runner on small fake stages: caching, skipping, --from / --to / --force, logs, errors."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from mocap.errors import FormatError, MocapError, UsageError
from mocap.pipeline.runner import Stage, format_run, run_session
from mocap.pipeline.session import check_keys, load_session


def _fake_stages(calls: list, fail: dict | None = None):
    """a: in.txt x [a] factor -> a.txt;  b: a.txt + [b] suffix -> b.txt;  c: b.txt upper-cased -> c.txt."""
    fail = fail if fail is not None else {}

    def settings(table, keys):
        def f(s):
            check_keys(s, table, s.table(table), keys)
            return dict(s.table(table))
        return f

    def run_a(ctx):
        calls.append("a")
        n = int(ctx.settings.get("factor", 1))
        (ctx.out / "a.txt").write_text(ctx.session.file("in.txt").read_text() * n)
        return {"chars": n}, {"a": 0.0}

    def run_b(ctx):
        calls.append("b")
        (ctx.out / "b.txt").write_text((ctx.out / "a.txt").read_text() + ctx.settings.get("suffix", ""))
        if fail.get("b"):
            raise RuntimeError("b broke half-way")
        return {"ok": 1}, {}

    def run_c(ctx):
        calls.append("c")
        (ctx.out / "sub").mkdir(exist_ok=True)
        (ctx.out / "sub" / "c.txt").write_text((ctx.out / "b.txt").read_text().upper())
        return {}, {}

    return [
        Stage("a", settings("a", ("factor",)), lambda s, st: [(s.file("in.txt"), "the input")],
              lambda st: ["a.txt"], run_a, tables=("a",)),
        Stage("b", settings("b", ("suffix",)), lambda s, st: [(s.root / "output" / "a.txt", "a's output")],
              lambda st: ["b.txt"], run_b),
        Stage("c", lambda s: {}, lambda s, st: [(s.root / "output" / "b.txt", "b's output")],
              lambda st: ["sub/c.txt"], run_c),
    ]


def _session(tmp_path: Path, a="factor = 2", b='suffix = "!"') -> Path:
    root = tmp_path / "take"
    root.mkdir(exist_ok=True)
    (root / "session.toml").write_text(f"[session]\nname = \"take\"\n\n[a]\n{a}\n\n[b]\n{b}\n")
    (root / "in.txt").write_text("xy")
    return root


@pytest.fixture(autouse=True)
def _known_tables(monkeypatch):
    from mocap.pipeline import session

    monkeypatch.setattr(session, "STAGE_TABLES", session.STAGE_TABLES + ("a", "b"))


def _status(res):
    return [s["status"] for s in res["stages"]]


def test_run_then_rerun_skips_everything(tmp_path):
    root, calls = _session(tmp_path), []
    res = run_session(root, stages=_fake_stages(calls), progress=None)
    assert _status(res) == ["done"] * 3 and calls == ["a", "b", "c"]
    assert (root / "output" / "sub" / "c.txt").read_text() == "XYXY!"
    rep = json.loads((root / "output" / "reports" / "a.json").read_text())
    assert rep["report"] == {"chars": 2} and rep["settings"] == {"factor": 2}
    t0 = time.perf_counter()
    res = run_session(root, stages=_fake_stages(calls), progress=None)
    assert time.perf_counter() - t0 < 1.0
    assert _status(res) == ["up to date"] * 3 and calls == ["a", "b", "c"]
    assert res["stages"][0]["report"] == {"chars": 2}  # the cached report
    assert "up to date" in format_run(res)


def test_changed_setting_reruns_that_stage_and_what_follows(tmp_path):
    root, calls = _session(tmp_path), []
    run_session(root, stages=_fake_stages(calls), progress=None)
    _session(tmp_path, b='suffix = "?"')
    calls.clear()
    res = run_session(root, stages=_fake_stages(calls), progress=None)
    assert _status(res) == ["up to date", "done", "done"] and calls == ["b", "c"]
    assert res["stages"][1]["why"] == "its settings changed"
    assert res["stages"][2]["why"] == "input output/b.txt changed"
    # a changed input reruns everything; an output with the same bytes stops the cascade
    (root / "in.txt").write_text("zz")
    calls.clear()
    run_session(root, stages=_fake_stages(calls), progress=None)
    assert calls == ["a", "b", "c"]
    _session(tmp_path, a="factor = 2 # same value, new comment", b='suffix = "?"')
    (root / "in.txt").write_text("zz")  # rewritten with the same bytes (new mtime)
    calls.clear()
    run_session(root, stages=_fake_stages(calls), progress=None)
    assert calls == []


def test_from_to_force(tmp_path):
    root, calls = _session(tmp_path), []
    with pytest.raises(MocapError, match="--from b uses the outputs of the a stage"):
        run_session(root, from_stage="b", stages=_fake_stages(calls), progress=None)
    res = run_session(root, to_stage="a", stages=_fake_stages(calls), progress=None)
    assert _status(res) == ["done", "not selected", "not selected"] and calls == ["a"]
    calls.clear()
    res = run_session(root, from_stage="b", stages=_fake_stages(calls), progress=None)
    assert _status(res) == ["not selected", "done", "done"] and calls == ["b", "c"]
    calls.clear()
    run_session(root, force=True, stages=_fake_stages(calls), progress=None)
    assert calls == ["a", "b", "c"]
    calls.clear()
    run_session(root, from_stage="b", to_stage="b", force=True, stages=_fake_stages(calls), progress=None)
    assert calls == ["b"]
    with pytest.raises(UsageError, match="comes after"):
        run_session(root, from_stage="c", to_stage="a", stages=_fake_stages(calls), progress=None)
    with pytest.raises(UsageError, match="unknown stage 'x'"):
        run_session(root, to_stage="x", stages=_fake_stages(calls), progress=None)


def test_outputs_changed_by_hand_are_kept_unless_force(tmp_path):
    root, calls = _session(tmp_path), []
    run_session(root, stages=_fake_stages(calls), progress=None)
    (root / "output" / "a.txt").write_text("hand edit")
    with pytest.raises(MocapError, match="a.txt: changed since 'mocap run' wrote it"):
        run_session(root, stages=_fake_stages(calls), progress=None)
    assert (root / "output" / "a.txt").read_text() == "hand edit"
    calls.clear()
    res = run_session(root, from_stage="b", stages=_fake_stages(calls), progress=None)  # use the edit
    assert calls == ["b", "c"] and (root / "output" / "b.txt").read_text() == "hand edit!"
    # a deleted output is simply made again
    (root / "output" / "sub" / "c.txt").unlink()
    calls.clear()
    res = run_session(root, from_stage="b", stages=_fake_stages(calls), progress=None)
    assert _status(res)[1:] == ["up to date", "done"] and calls == ["c"]


def test_foreign_output_not_overwritten(tmp_path):
    root, calls = _session(tmp_path), []
    (root / "output").mkdir()
    (root / "output" / "a.txt").write_text("mine")
    with pytest.raises(MocapError, match="exists and was not written by 'mocap run'"):
        run_session(root, stages=_fake_stages(calls), progress=None)
    assert calls == [] and (root / "output" / "a.txt").read_text() == "mine"
    run_session(root, force=True, stages=_fake_stages(calls), progress=None)
    assert (root / "output" / "a.txt").read_text() == "xyxy"


def test_failed_stage_then_rerun(tmp_path):
    root, calls = _session(tmp_path), []
    fail = {"b": True}
    with pytest.raises(MocapError, match="b stage failed: RuntimeError: b broke half-way"):
        run_session(root, stages=_fake_stages(calls, fail), progress=None)
    assert calls == ["a", "b"]
    fail["b"] = False
    calls.clear()
    res = run_session(root, stages=_fake_stages(calls, fail), progress=None)  # the partial b.txt is ours
    assert _status(res) == ["up to date", "done", "done"] and calls == ["b", "c"]
    logs = sorted((root / "output" / "logs").glob("run-*.log"))
    assert len(logs) == 2
    text = "".join(p.read_text() for p in logs)
    assert "b failed: b broke half-way" in text and "a: up to date" in text


def test_missing_input_names_file_and_stage(tmp_path):
    root, calls = _session(tmp_path), []
    (root / "in.txt").unlink()
    with pytest.raises(MocapError, match=r"in.txt: missing; the a stage needs it \(the input\)"):
        run_session(root, stages=_fake_stages(calls), progress=None)


def test_unknown_keys_name_the_closest(tmp_path):
    root = _session(tmp_path, a="factr = 2")
    with pytest.raises(FormatError, match=r"session.toml:5: \[a\]: unknown key 'factr'; did you mean"):
        run_session(root, stages=_fake_stages([]), progress=None)
    (root / "session.toml").write_text("[sesion]\nname = 1\n")
    with pytest.raises(FormatError, match=r"session.toml:1: unknown table \[sesion\]; did you mean 'sess"):
        load_session(root)
    (root / "session.toml").write_text("[session]\nname = 'x'\nfsp = 120\n")
    with pytest.raises(FormatError, match=r":3: \[session\]: unknown key 'fsp'; did you mean 'fps'"):
        load_session(root)
    (root / "session.toml").write_text("[session\n")
    with pytest.raises(FormatError, match="not valid TOML"):
        load_session(root)
    with pytest.raises(MocapError, match="not a session folder"):
        load_session(tmp_path / "nothing")


def test_progress_lines_when_not_a_terminal(tmp_path, capsys):
    root = _session(tmp_path)
    run_session(root, stages=_fake_stages([]), progress="auto")
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and err[0].startswith("[1/3] a ... done in") and "chars 2" in err[0]
    run_session(root, stages=_fake_stages([]), progress="auto")
    assert capsys.readouterr().err.splitlines() == ["[1/3] a: up to date", "[2/3] b: up to date",
                                                   "[3/3] c: up to date"]


def test_callback_sees_each_stage(tmp_path):
    root, events = _session(tmp_path), []
    run_session(root, stages=_fake_stages([]), progress=None, callback=lambda *e: events.append(e[:2]))
    assert events == [("start", "a"), ("end", "a"), ("start", "b"), ("end", "b"), ("start", "c"),
                      ("end", "c")]


def test_numpy_in_reports_becomes_json(tmp_path):
    import numpy as np

    root = _session(tmp_path)
    stages = _fake_stages([])
    st = stages[0]
    stages[0] = Stage(st.name, st.settings, st.inputs, st.outputs,
                      lambda ctx: (st.run(ctx)[0] | {"rms": np.float64(0.25), "per": np.arange(3)},
                                   {"t": np.float32(0.5)}), tables=st.tables)
    res = run_session(root, stages=stages, progress=None)
    assert res["stages"][0]["report"] == {"chars": 2, "rms": 0.25, "per": [0, 1, 2]}
    json.dumps(res)  # the run summary is plain JSON
    rep = json.loads((root / "output" / "reports" / "a.json").read_text())
    assert rep["timings"] == {"t": 0.5}


@pytest.mark.parametrize("text,match", [
    ("[session]\nname = 'x'\nfps = 0\n", r"session.toml:3: \[session\] fps: expected a frame rate in Hz "
                                           r"above 0"),
    ("[session]\nfps = -120.0\n", r":2: \[session\] fps: .* found -120.0"),
    ("[session]\nfps = nan\n", r":2: \[session\] fps: .* found nan"),
    ("[session]\nfps = 1e9\n", r":2: \[session\] fps: .*at most 100000"),
    ("[session]\nfps = true\n", r":2: \[session\] fps"),
    ("[capture]\nfps = 'fast'\n", r":2: \[capture\] fps"),
    ("[session]\nfps = 120\nframes = 1000000000000\n", r":3: \[session\] frames: expected a whole number "
                                                          r"from 0"),
    ("[session]\nframes = -1\n", r":2: \[session\] frames"),
    ("[session]\nframes = 2.5\n", r":2: \[session\] frames"),
    ("capture = 3\n[session]\nfps = 120\n", r"session.toml:1: capture: expected a table \[capture\], found a "
                                            r"value \(int 3\)"),
])
def test_session_values_checked(tmp_path, text, match):
    """load_session refuses rates outside (0, 100000] Hz (NaN too), frame counts outside [0, 10^9] and
    values where a table belongs, naming the line."""
    (tmp_path / "session.toml").write_text(text)
    with pytest.raises(FormatError, match=match):
        load_session(tmp_path)


def test_session_values_accepted(tmp_path):
    (tmp_path / "session.toml").write_text("[session]\nfps = 100000\nframes = 0\n[capture]\nfps = 59.94\n")
    assert load_session(tmp_path).data["session"]["fps"] == 100000
