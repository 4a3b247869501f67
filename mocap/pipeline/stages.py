"""The real stage table of ``mocap run``: calibrate -> reconstruct -> solve -> edit -> export.

Settings come from ``session.toml``: ``[calibration]``, ``[reconstruct]``, ``[solve]``, ``[[edit]]`` and
``[export]``. In a stage's table, the keys that name its inputs (board, images, skeleton, ...) are read by
the stage; every other key must be a field of the stage's Options dataclass (``CalibrationOptions``,
``ReconstructOptions``, ``SolveOptions``, found next to the entry point) and is passed to it by name. The
stage packages are imported only when a stage actually runs (or its options are checked).

Outputs (under ``SESSION/output/``): ``calibration.toml``; ``markers.trc``; ``stages/solved.bvh``,
``markerset.toml`` and ``skeleton.bvh`` (the subject, calibrated when ``fit_skeleton``);
``stages/edited.bvh``;
``motion.bvh`` (and ``markers.c3d`` when ``[export] markers = "c3d"``); ``reports/STAGE.json``.
"""

from __future__ import annotations

import dataclasses
import importlib
import shutil
import time
from pathlib import Path

from mocap.errors import FormatError, MocapError
from mocap.pipeline.runner import Stage, StageContext
from mocap.pipeline.session import Session, check_keys

__all__ = ["default_stages", "options_class", "stage_options"]

# keys of each stage table that name inputs (read by the stage, not Options fields)
CALIBRATION_INPUTS = ("use", "board", "images", "floor", "wand", "wand_spacing", "wand_fps", "intrinsics",
                      "intrinsics_only")
SOLVE_INPUTS = ("skeleton", "markerset", "static", "fit_skeleton", "bvh_units")
EXPORT_KEYS = {"bvh_units": "cm", "bvh_up": "y", "order": None, "precision": 6, "markers": "trc"}

_OPTION_CLASSES = {  # table: (package, its entry point, names the Options class may have)
    "calibration": ("mocap.calibrate", "calibrate_session", ("CalibrateOptions", "CalibrationOptions")),
    "reconstruct": ("mocap.reconstruct", "reconstruct_session", ("ReconstructOptions",
                                                                 "ReconstructionOptions")),
    "solve": ("mocap.solve", "solve", ("SolveOptions", "SolverOptions")),
}


def options_class(table: str):
    """The Options dataclass of the stage whose settings are ``[table]`` (MocapError if the stage's package
    does not provide one yet)."""
    module, entry, names = _OPTION_CLASSES[table]
    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        raise MocapError(f"the {table} stage is not available ({module}: {e})") from None
    fn = getattr(mod, entry, None)
    if fn is None:
        raise MocapError(f"the {table} stage is not available ({module} has no {entry})")
    for m in (mod, importlib.import_module(fn.__module__)):  # the package, or the entry point's module
        for n in names:
            cls = getattr(m, n, None)
            if cls is not None and dataclasses.is_dataclass(cls):
                return cls
    raise MocapError(f"the {table} stage is not available ({module} has no {names[0]})")


def _coerce(session: Session, table: str, key: str, value, f: dataclasses.Field):
    """A TOML value for an Options field: ints accepted for floats, lists for tuples; other type
    mismatches against the field's default are errors naming the key."""
    default = f.default if f.default is not dataclasses.MISSING else None
    bad = None
    if isinstance(default, bool):
        if not isinstance(value, bool):
            bad = "true or false"
    elif isinstance(default, int | float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            bad = "a number"
        elif isinstance(default, int) and not isinstance(value, int):
            bad = "a whole number"
        elif isinstance(default, float):
            value = float(value)
    elif isinstance(default, str):
        if not isinstance(value, str):
            bad = "a string"
    elif isinstance(default, tuple):
        if isinstance(value, list):
            value = tuple(value)
        elif not isinstance(value, tuple):
            bad = "an array"
    if bad:
        raise FormatError(str(session.path), f"[{table}] {key}: expected {bad}, found {value!r}",
                          session.line_of(table, key))
    return value


def stage_options(session: Session, table: str, inputs: tuple[str, ...]) -> tuple[dict, dict]:
    """(inputs, options) of a stage table: unknown keys are errors naming the closest valid key."""
    values = session.table(table)
    cls = options_class(table)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    check_keys(session, table, values, set(inputs) | set(fields))
    ins = {k: v for k, v in values.items() if k in inputs}
    opts = {k: _coerce(session, table, k, v, fields[k]) for k, v in values.items() if k in fields}
    return ins, opts


def _make_options(table: str):
    def make(settings: dict):
        return options_class(table)(**settings["options"])

    return make


def _jsonable(d: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


# ------------------------------------------------------------------------------------------------- calibrate

def _cal_settings(s: Session) -> dict:
    values = s.table("calibration")
    use = values.get("use")
    if use is not None:
        check_keys(s, "calibration", values, CALIBRATION_INPUTS)
        if use == "truth":
            path = s.table("truth").get("calibration")
            if not path:
                raise FormatError(str(s.path), "[calibration] use = \"truth\" but [truth] has no calibration",
                                  s.line_of("calibration", "use"))
        elif isinstance(use, str):
            path = use
        else:
            raise FormatError(str(s.path), f"[calibration] use: expected \"truth\" or a file name, found "
                              f"{use!r}", s.line_of("calibration", "use"))
        return {"use": str(path), "inputs": {}, "options": {}}
    if not values:
        raise FormatError(str(s.path), "no [calibration] table: give the board images, floor and wand, or "
                          "use = \"FILE.toml\" (or \"truth\") for a known calibration", None)
    ins, opts = stage_options(s, "calibration", CALIBRATION_INPUTS)
    return {"use": None, "inputs": ins, "options": _jsonable(opts)}


def _cal_inputs(s: Session, st: dict) -> list[tuple[Path, str]]:
    if st["use"]:
        return [(s.file(st["use"]), "[calibration] use")]
    out = []
    for k in ("images", "floor", "wand", "intrinsics"):
        v = st["inputs"].get(k)
        if isinstance(v, str):
            out.append((s.file(v), f"[calibration] {k}"))
    return out


def _cal_run(ctx: StageContext) -> tuple[dict, dict]:
    from mocap.io.calibration_toml import read_calibration, write_calibration

    dst = ctx.out / "calibration.toml"
    if ctx.settings["use"]:
        src = ctx.session.file(ctx.settings["use"])
        t0 = time.perf_counter()
        rig, meta = read_calibration(src)  # checked, then copied byte for byte
        shutil.copyfile(src, dst)
        return ({"source": str(ctx.settings["use"]), "cameras": rig.n_cameras,
                 "error": meta.get("error")}, {"copy": time.perf_counter() - t0})
    from mocap.calibrate import calibrate_session

    res = calibrate_session(ctx.session.root, options=ctx.options)
    write_calibration(dst, res.rig, res.metadata)
    return res.report, res.timings


def _cal_options(settings: dict):
    return None if settings["use"] else options_class("calibration")(**settings["options"])


# ----------------------------------------------------------------------------------------------- reconstruct

def _rec_settings(s: Session) -> dict:
    _, opts = stage_options(s, "reconstruct", ())
    return {"options": _jsonable(opts), "session": s.table("session"), "capture": s.table("capture"),
            "subject": s.table("subject"),
            "truth": {k: v for k, v in s.table("truth").items()
                      if k in ("markerset", "skeleton", "bvh_units")}}


def _subject_file(s: Session, key: str) -> str | None:
    """The subject's skeleton or marker set: ``[subject]``, else the synthetic session's ``[truth]``."""
    return s.table("subject").get(key) or s.table("truth").get(key)


def _rec_inputs(s: Session, st: dict) -> list[tuple[Path, str]]:
    det = st["capture"].get("detections")
    if not det:
        raise FormatError(str(s.path), "[capture] detections: missing (the reconstruct stage reads the 2D "
                          "detections from it)", s.line_of("capture"))
    out = [(s.file(det), "[capture] detections"), (s.root / "output" / "calibration.toml",
                                                   "the calibrate stage's output")]
    for k in ("markerset", "skeleton"):
        v = _subject_file(s, k)
        if v:
            out.append((s.file(v), f"the subject's {k}"))
    return out


def _rec_run(ctx: StageContext) -> tuple[dict, dict]:
    from mocap.io.markers_file import write_markers
    from mocap.reconstruct import reconstruct_session

    res = reconstruct_session(ctx.session.root, calibration=ctx.out / "calibration.toml", options=ctx.options)
    write_markers(ctx.out / "markers.trc", res.markers, overwrite=True)
    return res.report, res.timings


# ----------------------------------------------------------------------------------------------------- solve

def _solve_settings(s: Session) -> dict:
    ins, opts = stage_options(s, "solve", SOLVE_INPUTS)
    for k in ("skeleton", "markerset"):
        if not ins.get(k):
            v = _subject_file(s, k)
            if not v:
                raise FormatError(str(s.path), f"[solve] {k}: missing (no [subject] or [truth] {k} either); "
                                  "the solve stage needs the subject's skeleton and marker set",
                                  s.line_of("solve"))
            ins[k] = v
    ins.setdefault("bvh_units",
                   s.table("subject").get("bvh_units") or s.table("truth").get("bvh_units") or "cm")
    ins.setdefault("fit_skeleton", False)
    return {"inputs": ins, "options": _jsonable(opts)}


def _solve_inputs(s: Session, st: dict) -> list[tuple[Path, str]]:
    ins = st["inputs"]
    out = [(s.root / "output" / "markers.trc", "the reconstruct stage's output"),
           (s.file(ins["skeleton"]), "[solve] skeleton"), (s.file(ins["markerset"]), "[solve] markerset")]
    if ins.get("static"):
        out.append((s.file(ins["static"]), "[solve] static"))
    return out


def _rest(skeleton, frame_time: float):
    import numpy as np

    from mocap.motion import Motion

    rot = np.zeros((1, skeleton.n_joints, 4))
    rot[..., 0] = 1.0
    return Motion(skeleton, rot, np.asarray(skeleton.offsets)[skeleton.position_joints][None], frame_time)


def _solve_run(ctx: StageContext) -> tuple[dict, dict]:
    from mocap.io.bvh import read_bvh, write_bvh
    from mocap.io.markers_file import read_markers
    from mocap.io.markerset_toml import read_markerset, write_markerset
    from mocap.solve import solve

    ins, s = ctx.settings["inputs"], ctx.session
    markers = read_markers(ctx.out / "markers.trc")
    skeleton = read_bvh(s.file(ins["skeleton"]), units=ins["bvh_units"]).skeleton
    markerset = read_markerset(s.file(ins["markerset"]))
    static = read_markers(s.file(ins["static"])) if ins.get("static") else None
    res = solve(markers, skeleton, markerset, static=static, fit_skeleton=bool(ins["fit_skeleton"]),
                options=ctx.options)
    (ctx.out / "stages").mkdir(exist_ok=True)
    write_bvh(res.motion, ctx.out / "stages" / "solved.bvh", precision=7)
    write_markerset(res.markerset, ctx.out / "markerset.toml")
    write_bvh(_rest(res.skeleton, res.motion.frame_time), ctx.out / "skeleton.bvh", precision=7)
    return res.report, res.timings


# ------------------------------------------------------------------------------------------------------ edit

def _edit_settings(s: Session) -> dict:
    from mocap.edit.ops import OPS

    ops = []
    for i, table in enumerate(s.data.get("edit") or []):
        t = {k.replace("-", "_"): v for k, v in table.items()}
        name = t.pop("op", None)
        if name not in OPS:
            raise FormatError(str(s.path), f"[[edit]] {i + 1}: op must be one of {', '.join(OPS)}, "
                              f"not {name!r}", s.line_of("edit", "op", i))
        check_keys(s, "edit", t, {o.name for o in OPS[name].options}, index=i)
        ops.append({"op": name, "options": t})
    return {"ops": ops}


def _edit_inputs(s: Session, st: dict) -> list[tuple[Path, str]]:
    out = [(s.root / "output" / "stages" / "solved.bvh", "the solve stage's output")]
    for i, op in enumerate(st["ops"]):  # clips and poses the operations read
        for k, v in op["options"].items():
            for x in v if isinstance(v, list) else [v]:
                if isinstance(x, str) and x.lower().endswith(".bvh"):
                    out.append((s.file(x), f"[[edit]] {i + 1} ({op['op']}) {k}"))
    return out


def _edit_run(ctx: StageContext) -> tuple[dict, dict]:
    from mocap.edit.ops import Context, apply_op
    from mocap.errors import UsageError
    from mocap.io.bvh import read_bvh, write_bvh

    src, dst = ctx.out / "stages" / "solved.bvh", ctx.out / "stages" / "edited.bvh"
    ops = ctx.settings["ops"]
    if not ops:
        shutil.copyfile(src, dst)
        return {"operations": 0}, {}
    motion = read_bvh(src)
    frames_in = motion.n_frames
    ec = Context(read=lambda p: read_bvh(p), base=ctx.session.root)
    timings = {}
    for i, op in enumerate(ops, 1):
        t0 = time.perf_counter()
        try:
            motion = apply_op(op["op"], motion, dict(op["options"]), ec)
        except MocapError as e:
            kind = UsageError if isinstance(e, UsageError) else MocapError
            raise kind(f"{ctx.session.path}: [[edit]] {i} ({op['op']}): {e}") from None
        timings[f"{i} {op['op']}"] = time.perf_counter() - t0
    write_bvh(motion, dst, precision=7)
    return {"operations": len(ops), "frames_in": frames_in, "frames_out": motion.n_frames,
            "fps": motion.fps}, timings


# ---------------------------------------------------------------------------------------------------- export

def _export_settings(s: Session) -> dict:
    values = s.table("export")
    check_keys(s, "export", values, EXPORT_KEYS)
    st = {**EXPORT_KEYS, **values}
    if st["markers"] not in ("trc", "c3d", "both"):
        raise FormatError(str(s.path), f"[export] markers: expected \"trc\", \"c3d\" or \"both\", found "
                          f"{st['markers']!r}", s.line_of("export", "markers"))
    if st["bvh_up"] not in ("y", "z"):
        raise FormatError(str(s.path), f"[export] bvh_up: expected \"y\" or \"z\", found {st['bvh_up']!r}",
                          s.line_of("export", "bvh_up"))
    return st


def _export_outputs(st: dict) -> list[str]:
    return ["motion.bvh"] + (["markers.c3d"] if st["markers"] in ("c3d", "both") else [])


def _export_run(ctx: StageContext) -> tuple[dict, dict]:
    from mocap.io.bvh import read_bvh, write_bvh

    st = ctx.settings
    t0 = time.perf_counter()
    motion = read_bvh(ctx.out / "stages" / "edited.bvh")
    try:
        write_bvh(motion, ctx.out / "motion.bvh", order=st["order"], precision=int(st["precision"]),
                  units=st["bvh_units"], up=st["bvh_up"])
    except ValueError as e:
        raise MocapError(f"{ctx.session.path}: [export]: {e}") from None
    timings = {"bvh": time.perf_counter() - t0}
    if st["markers"] in ("c3d", "both"):
        from mocap.io.markers_file import read_markers, write_markers

        t0 = time.perf_counter()
        write_markers(ctx.out / "markers.c3d", read_markers(ctx.out / "markers.trc"), overwrite=True)
        timings["c3d"] = time.perf_counter() - t0
    return {"frames": motion.n_frames, "fps": motion.fps, "joints": motion.skeleton.n_joints,
            "bvh_units": st["bvh_units"], "bvh_up": st["bvh_up"]}, timings


def default_stages() -> list[Stage]:
    return [
        Stage("calibrate", _cal_settings, _cal_inputs, lambda st: ["calibration.toml"], _cal_run,
              code=("mocap/calibrate", "mocap/io/calibration_toml.py", "mocap/camera_model.py",
                    "mocap/cameras.py", "mocap/pipeline/stages.py"), options=_cal_options,
              tables=("calibration", "truth")),
        Stage("reconstruct", _rec_settings, _rec_inputs, lambda st: ["markers.trc"], _rec_run,
              code=("mocap/reconstruct", "mocap/io", "mocap/camera_model.py", "mocap/markerset.py",
                    "mocap/pipeline/stages.py"), options=_make_options("reconstruct"),
              tables=("reconstruct", "session", "capture", "subject", "truth")),
        Stage("solve", _solve_settings, _solve_inputs,
              lambda st: ["stages/solved.bvh", "markerset.toml", "skeleton.bvh"], _solve_run,
              code=("mocap/solve", "mocap/kinematics.py", "mocap/rotations", "mocap/io", "mocap/skeleton.py",
                    "mocap/motion.py", "mocap/pipeline/stages.py"), options=_make_options("solve"),
              tables=("solve", "subject", "truth")),
        Stage("edit", _edit_settings, _edit_inputs, lambda st: ["stages/edited.bvh"], _edit_run,
              code=("mocap/edit", "mocap/io/bvh.py", "mocap/pipeline/stages.py"), tables=("edit",)),
        Stage("export", _export_settings, lambda s, st: [(s.root / "output" / "stages" / "edited.bvh",
                                                          "the edit stage's output")],
              _export_outputs, _export_run, code=("mocap/io", "mocap/pipeline/stages.py"),
              tables=("export",)),
    ]
