"""Entry point of the ``mocap`` command: sub-command dispatch, one-line errors and exit codes.

Exit codes: 0 success, 1 failure (bad input file, I/O), 2 usage error, 130 interrupted.
No traceback is printed unless ``--debug`` is given.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from mocap import __version__
from mocap.errors import MocapError, UsageError

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line (and exits 2)."""

    def error(self, message):  # noqa: D401 - argparse API
        raise UsageError(f"{self.prog}: {message} (see '{self.prog} --help')")


def build_parser() -> argparse.ArgumentParser:
    from cli import (
        bvh_commands,
        calibrate_commands,
        edit_commands,
        pipeline_commands,
        reconstruct_commands,
        solve_commands,
        synth_commands,
    )

    parser = _Parser(prog="mocap", description="Optical motion-capture processing pipeline.")
    parser.add_argument("--version", action="version", version=f"mocap {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    bvh_commands.register(sub)
    edit_commands.register(sub)
    synth_commands.register(sub)
    calibrate_commands.register(sub)
    reconstruct_commands.register(sub)
    solve_commands.register(sub)
    pipeline_commands.register(sub)
    return parser


@contextlib.contextmanager
def _one_line_warnings(debug: bool):
    """For a command: the library's warnings (``MocapWarning``) shown every time (unless a filter of the
    user's says otherwise) as one ``warning: ...`` line on stderr (with ``--debug``, as Python shows them:
    where they were raised). Filters and formatting are restored afterwards."""
    import warnings

    from mocap.errors import MocapWarning

    shown = warnings.formatwarning

    def one_line(message, category, filename, lineno, line=None):
        if issubclass(category, MocapWarning) and not debug:
            return f"warning: {message}\n"
        return shown(message, category, filename, lineno, line)

    with warnings.catch_warnings():
        warnings.simplefilter("always", MocapWarning, append=True)  # every seam of a batch
        warnings.formatwarning = one_line
        try:
            yield
        finally:
            warnings.formatwarning = shown


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    if debug:  # anywhere on the line, as the errors' hint says ('mocap edit warp ... --debug' too)
        argv = ["--debug", *(a for a in argv if a != "--debug")]
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        with _one_line_warnings(debug):
            return int(args.run(args) or EXIT_OK)
    except UsageError as e:
        if debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except MocapError as e:
        if debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_FAILURE
    except Exception as e:  # an unexpected bug: still one line, unless --debug
        if debug:
            raise
        print(f"error: internal error: {type(e).__name__}: {e} (run with --debug for the traceback)",
              file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
