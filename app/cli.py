"""The ``strider`` command line: one sub-command per pipeline stage.

Each sub-command lives in its own ``app/cmd_*.py`` module exposing ``register(subparsers)``; this
module only assembles them, turns our :class:`~stereo.errors.InputError` into one line on stderr with
exit status 2, and leaves bugs as tracebacks.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
import threading

from app import __version__
from stereo.errors import InputError

# Sub-command modules, in the order `strider --help` lists them.
COMMAND_MODULES = (
    "app.cmd_track",
    "app.cmd_eval",
    "app.cmd_stereo",
    "app.cmd_synth",
    "app.cmd_model",
    "app.cmd_rig",
    "app.cmd_render",
    "app.cmd_plot",
    "app.cmd_batch",
    "app.cmd_calibrate",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="strider",
        description="Recover the 3-D motion of a walking or running person from trinocular stereo video "
        "(Urtasun & Fua, ECCV 2004).",
    )
    parser.add_argument("--version", action="version", version=f"strider {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debugging detail")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue  # a stage not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    # SIGTERM (kill, timeout, a job scheduler) unwinds like Ctrl-C, so temporary outputs are removed
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main_thread else None
    try:
        result = args.func(args)
    except InputError as e:
        print(f"strider: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("strider: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("strider: terminated", file=sys.stderr)
        return 143
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
    return int(result or 0)


class Terminated(BaseException):
    """Raised by SIGTERM while a command runs (a BaseException, like KeyboardInterrupt, so cleanups run)."""


def _on_sigterm(signum, frame) -> None:
    raise Terminated


if __name__ == "__main__":
    sys.exit(main())
