"""A session folder's ``session.toml``, read and checked: known tables, known keys (an unknown key is an
error naming it, its line and the closest valid key), paths relative to the folder."""

from __future__ import annotations

import difflib
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from mocap.errors import FormatError, MocapError

__all__ = ["Session", "load_session", "check_keys", "KNOWN_KEYS"]

# Keys of the tables that are not stage options (the synthetic sessions write them; real ones may too).
KNOWN_KEYS: dict[str, tuple[str, ...]] = {
    "session": ("name", "created_by", "seed", "fps", "frames", "units", "up", "motion", "cameras",
                "resolution"),
    "capture": ("detections", "labelled", "noise_px", "ghost_rate", "dropout", "images", "fps"),
    "truth": ("calibration", "markers", "motion", "skeleton", "markerset", "bvh_units", "bvh_up"),
    "subject": ("skeleton", "markerset", "static", "bvh_units", "bvh_up"),
}
MAX_FPS = 100_000.0  # Hz: the fastest high-speed mocap cameras run at a few thousand
MAX_FRAMES = 1_000_000_000  # [session] frames: about 96 days at 120 Hz
STAGE_TABLES = ("calibration", "reconstruct", "solve", "edit", "export")


@dataclass
class Session:
    """root: the folder; path: its session.toml; text: the file; data: the parsed tables."""

    root: Path
    path: Path
    text: str
    data: dict

    def table(self, name: str) -> dict:
        t = self.data.get(name, {})
        return t if isinstance(t, dict) else {}

    def file(self, rel) -> Path:
        p = Path(rel)
        return p if p.is_absolute() else self.root / p

    def line_of(self, table: str, key: str | None = None, index: int | None = None) -> int | None:
        """Line (1-based) of ``key`` in ``[table]`` (the ``index``-th ``[[table]]``), or of the header."""
        lines = self.text.splitlines()
        header = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
        seen = -1
        inside = False
        head_line = None
        for n, line in enumerate(lines, 1):
            m = header.match(line)
            if m:
                inside = m.group(1).strip().strip('"') == table
                if inside:
                    seen += 1
                    if index is not None and seen != index:
                        inside = False
                    elif head_line is None or index is not None:
                        head_line = n
                continue
            if inside and key is not None and re.match(rf"^\s*\"?{re.escape(key)}\"?\s*=", line):
                return n
        return head_line


def load_session(folder) -> Session:
    """Read ``folder/session.toml`` (FormatError with the line for bad TOML; MocapError when absent) and
    check its table names and the keys of the non-stage tables."""
    root = Path(folder)
    path = root / "session.toml"
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise MocapError(f"{root}: not a session folder (no session.toml)") from None
    except OSError as e:
        raise MocapError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise FormatError(str(path), f"not UTF-8 text (byte {e.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise FormatError(str(path), f"not valid TOML: {e}", int(m.group(1)) if m else None) from None
    s = Session(root, path, text, data)
    valid = set(KNOWN_KEYS) | set(STAGE_TABLES)
    for name, value in data.items():
        if name not in valid:
            raise FormatError(str(path), f"unknown table [{name}]{_closest(name, valid)}", s.line_of(name))
        if name == "edit":
            if not (isinstance(value, list) and all(isinstance(t, dict) for t in value)):
                raise FormatError(str(path), "edit: expected [[edit]] tables (one per operation)",
                                  s.line_of(name))
        elif not isinstance(value, dict):
            raise FormatError(str(path), f"{name}: expected a table [{name}], found {_kind(value)}",
                              _top_level_line(text, name))
    for name, keys in KNOWN_KEYS.items():
        check_keys(s, name, s.table(name), keys)
    for table in ("session", "capture"):
        _check_rate(s, table)
    frames = s.table("session").get("frames")
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, int)
                               or not 0 <= frames <= MAX_FRAMES):
        raise FormatError(str(path), f"[session] frames: expected a whole number from 0 to {MAX_FRAMES}, "
                          f"found {frames!r}", s.line_of("session", "frames"))
    return s


def _check_rate(s: Session, table: str) -> None:
    fps = s.table(table).get("fps")
    if fps is None:
        return
    ok = isinstance(fps, int | float) and not isinstance(fps, bool) and 0 < fps <= MAX_FPS  # NaN fails too
    if not ok:
        raise FormatError(str(s.path), f"[{table}] fps: expected a frame rate in Hz above 0 and at most "
                          f"{MAX_FPS:g}, found {fps!r}", s.line_of(table, "fps"))


def _kind(value) -> str:
    return f"a value ({type(value).__name__} {value!r:.40})"


def _top_level_line(text: str, key: str) -> int | None:
    """Line of ``key = ...`` before the first table header (a top-level value)."""
    for n, line in enumerate(text.splitlines(), 1):
        if re.match(r"^\s*\[", line):
            return None
        if re.match(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*=", line):
            return n
    return None


def _closest(word: str, options) -> str:
    m = difflib.get_close_matches(word, sorted(options), n=1, cutoff=0.5)
    return f"; did you mean {m[0]!r}?" if m else f"; expected one of {', '.join(sorted(options))}"


def check_keys(session: Session, table: str, values: dict, valid, index: int | None = None) -> None:
    """FormatError naming the first key of ``values`` not in ``valid``, its line and the closest valid key."""
    valid = set(valid)
    for k in values:
        if k not in valid:
            where = f"[[{table}]] {index + 1}" if index is not None else f"[{table}]"
            raise FormatError(str(session.path), f"{where}: unknown key {k!r}{_closest(k, valid)}",
                              session.line_of(table, k, index))
