"""Property-based fuzzing of every reader: random mutations (bit flips, byte changes, insertions, deletions,
truncation, duplicated or swapped runs, edge-case tokens) of a valid file of each format. Only a clean
result or a `MocapError` may come out: any other exception is a crash. Bounded for the default run; the
long runs are ``bench/fuzz_readers.py`` (counts in docs/reliability.md)."""

from __future__ import annotations

import importlib.util
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocap.errors import MocapError

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_broken", ROOT / "tests" / "data" / "make_broken.py")
mb = sys.modules.get("make_broken")
if mb is None:
    mb = importlib.util.module_from_spec(_spec)
    sys.modules["make_broken"] = mb
    _spec.loader.exec_module(mb)

VALID = mb.valid_files()
# Examples per reader: the fast in-memory parsers get more.
EXAMPLES = {"bvh": 200, "trc": 200, "c3d": 200, "markerset": 200, "calibration": 150, "session": 100,
            "detections": 150, "npz": 100, "image": 60, "wand": 150, "edit_script": 150}
# Crashes found in modules owned elsewhere, reported in docs/reliability.md: those readers still run (so a
# fix is noticed) but the listed exception types are tolerated: {reader: [(type, text in the message)]}.
# Empty: every crash found so far is fixed.
TOLERATED: dict[str, list[tuple[type, str]]] = {}

_op = st.tuples(st.sampled_from(mb.MUTATIONS), st.integers(0, 1 << 20), st.integers(0, 255),
                st.integers(1, 64))
_ops = st.lists(_op, min_size=1, max_size=6)


def _check(reader: str, data: bytes):
    with tempfile.TemporaryDirectory() as d:
        try:
            mb.READERS[reader](data, Path(d))
        except MocapError as e:
            if reader in mb.ONE_LINE:
                msg = str(e)
                assert "\n" not in msg and "\r" not in msg and len(msg) < 400, msg
        except Exception as e:
            if not any(isinstance(e, t) and text in str(e) for t, text in TOLERATED.get(reader, [])):
                raise


@pytest.mark.parametrize("reader", list(mb.READERS))
def test_fuzz_reader(reader):
    seed = VALID[reader]

    @settings(max_examples=EXAMPLES[reader], deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(_ops)
    def run(ops):
        _check(reader, mb.mutate(seed, ops))

    run()


@pytest.mark.parametrize("reader", ["bvh", "trc", "markerset", "c3d"])
def test_fuzz_random_bytes(reader):
    """Arbitrary bytes (not derived from a valid file)."""

    @settings(max_examples=100, deadline=None, derandomize=True, database=None)
    @given(st.binary(max_size=2048))
    def run(data):
        _check(reader, data)

    run()


def test_mutate_is_deterministic():
    ops = [("flip", 5, 3, 1), ("token", 100, 7, 1), ("swap", 3, 11, 9), ("truncate", 400, 0, 1)]
    assert mb.mutate(VALID["bvh"], ops) == mb.mutate(VALID["bvh"], ops)
    assert mb.mutate(b"", ops) == mb.mutate(b"", ops)
