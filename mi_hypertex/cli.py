"""The ``mi-hypertex`` command line: the dispatcher.  Every sub-command (``render``,
``info``, ``simulate``, ``animate``, ``fit``, …) lives in :mod:`mi_hypertex.commands`.

Every user error (missing file, bad ``-D``, a scene Mitsuba or one of our plugins
rejects) prints ``mi-hypertex: error: <message>`` on stderr and exits with status 2;
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import os
import sys

from ._env import VARIANT_ENV
from .commands._args import PROG, CLIError
from .scene import SceneError, clean_message

__all__ = ["PROG", "CLIError", "build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``mi-hypertex render: error: …``, exit 2) instead of
    the usage block; ``-h`` still shows the usage."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} -h)\n")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    from . import commands

    common = _Parser(add_help=False)
    common.add_argument("-m", "--variant", help=f"Mitsuba variant (default: ${VARIANT_ENV}, "
                        "else cuda_ad_rgb with a GPU, else llvm_ad_rgb)")
    common.add_argument("-t", "--threads", type=_threads, metavar="N",
                        help="worker threads of Dr.Jit's LLVM backend (default: all cores)")
    common.add_argument("--debug", action="store_true", help="show tracebacks on errors")

    parser = _Parser(prog=PROG, description="Hypertextures for Mitsuba 3.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in commands.COMMANDS:
        importlib.import_module(f"{commands.__name__}.{name}").add_parser(sub, common)
    return parser


def _threads(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of threads, got '{text}'")
    return value


def _error(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse has printed its message (exit 2) or help (0)
        return int(e.code or 0)
    try:
        from . import ensure_started
        ensure_started(args.variant)
        if args.variant:             # validated: child processes (Ray workers) follow it
            os.environ[VARIANT_ENV] = args.variant
        if not getattr(args, "threads", None):
            return args.func(args)
        import drjit as dr
        before = dr.thread_count()
        dr.set_thread_count(args.threads)
        try:
            return args.func(args)
        finally:                     # main() called in-process (tests, scripts)
            dr.set_thread_count(before)
    except (SceneError, CLIError, ImportError, ValueError, TypeError, OSError,
            RuntimeError) as e:
        if args.debug:
            raise
        from .atomic import OutputPathError
        from .guard import NonFinitePixelsError
        from .validation import ParameterError
        message = clean_message(e)
        ours = isinstance(e, (SceneError, CLIError, NonFinitePixelsError, ParameterError,
                              OutputPathError)) or "mi_hypertex" in message
        return _error(message + ("" if ours else " (--debug shows where)"))
    except KeyboardInterrupt:
        return _error("interrupted")


if __name__ == "__main__":
    # `python -m mi_hypertex.cli`: run the package's module, not this __main__ copy, so
    # that the exceptions raised by mi_hypertex.commands are the classes main() catches.
    from mi_hypertex.cli import main as _main
    sys.exit(_main())
