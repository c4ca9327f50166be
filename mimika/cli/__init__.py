"""The ``mimika`` command: one console script with subcommands.

Each subcommand lives in its own module with ``register(subparsers)``, which adds a parser and
sets ``func(args) -> int``.  :func:`main` turns any :class:`~mimika.errors.MimikaError` (and
unreadable files) into one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import select
import signal
import sys
import threading
import warnings
from pathlib import Path

from mimika import __version__
from mimika._junit import Case, write_junit
from mimika.cli import clean as _clean_cmd
from mimika.cli import diff as _diff_cmd
from mimika.cli import fiducials as _fiducials_cmd
from mimika.cli import info as _info_cmd
from mimika.cli import render as _render_cmd
from mimika.cli import retarget as _retarget_cmd
from mimika.cli import rig as _rig_cmd
from mimika.cli import export_usd as _export_usd_cmd
from mimika.cli import run as _run_cmd
from mimika.cli import solve as _solve_cmd
from mimika.errors import MimikaError, MimikaWarning

__all__ = ["main", "build_parser"]

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS: tuple = (
    _run_cmd,
    _info_cmd,
    _clean_cmd,
    _fiducials_cmd,
    _retarget_cmd,
    _rig_cmd,
    _render_cmd,
    _export_usd_cmd,
    _solve_cmd,
    _diff_cmd,
)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: what was expected and what came, no usage block (exit 2),
    and no abbreviated options: ``--despik`` is refused, not run as ``--despike`` (a script's
    prefix would change meaning when an option is added). Subcommand parsers are of the same
    class (``add_subparsers`` uses the parent's).

    A value that starts with a minus and then a number or ``inf`` is a value, not an option:
    ``--neck-band -1e3 -2e3``, ``--jaw-pivot -5,60,10``, ``--bounds -inf:1`` and
    ``--camera -300,0,500:0,0,0`` parse as written (plain argparse takes only ``-12`` and
    ``-1.5`` for values, and refused these as "expected one argument"). No mimika option is
    spelt so, so nothing is lost."""

    # argparse's own rule for "a negative number, so positional", widened: a minus, then a
    # digit, ".digit" or inf / infinity (then the end or a list separator).
    _NEGATIVE_VALUE = re.compile(r"^-(?:\.?\d|inf(?:inity)?(?:$|[,:]))", re.IGNORECASE)

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = self._NEGATIVE_VALUE

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mimika",
        description="Marker-based facial performance capture: rig a scanned face from markers "
        "(Peszor et al., Eq. 8), retarget takes, render frames offscreen, export UsdSkel.",
    )
    parser.add_argument("--version", action="version", version=f"mimika {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    parser.set_defaults(_commands=sub.choices)  # the subcommand parsers, to report an unknown option as theirs
    for mod in COMMANDS:
        mod.register(sub)
    return parser


def _warn_line(command: str):
    """``warnings.showwarning`` for a command: one line named as its errors are
    (``mimika retarget: warning: ...``), without Python's file, line and source."""
    def show(message, category, filename, lineno, file=None, line=None):
        sys.stderr.write(f"mimika {command}: warning: {message}\n")
    return show


def _junit_error(args, message: str) -> None:
    """A command asked for ``--junit`` and stopped on bad input: its report is one error case
    with the message, so that a CI server does not read a report an earlier run left there as
    this run's. Only a file that is absent or a JUnit report already is written (the error may
    be that --junit names an input)."""
    path = getattr(args, "junit", None)
    if not path:
        return
    p = Path(path)
    try:
        if p.exists():
            if not p.is_file():
                return
            with open(p, "rb") as fh:  # a JUnit report names <testsuites> in its first lines
                if b"<testsuites" not in fh.read(512):
                    return
        write_junit(p, f"mimika {args.command}", [Case(f"mimika {args.command}", f"mimika.{args.command}", error=message)],
                    failure_type=f"mimika.{args.command}")
    except (OSError, MimikaError):  # the error already said is the one that counts
        pass


def _stdout_closed() -> bool:
    """Whether the broken pipe is our stdout (its reader went away: the pipe's write end polls as
    an error), not some other pipe, which is reported as an error."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poll.poll(0))
    except (OSError, ValueError, AttributeError):  # no fileno (captured), or no poll on this platform
        return True


class _Terminated(BaseException):
    """SIGTERM (a batch scheduler's kill) as an exception, so that the temporary file of an output
    being written is removed on the way out, as for Ctrl-C. Not an Exception: nothing catches it
    by accident."""


def _raise_terminated(signum, frame):
    raise _Terminated


@contextlib.contextmanager
def _sigterm_as_exception():
    """While a command runs in the main thread, SIGTERM raises :class:`_Terminated`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 a check failed, 2 bad input,
    130 interrupted by Ctrl-C, 143 terminated by SIGTERM; neither leaves a temporary file)."""
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # `mimika retarget ... --bogus`: the subcommand's error (and its --help); `mimika --bogus info`: the top level's
        words = list(sys.argv[1:] if argv is None else argv)
        before = words[: words.index(args.command)] if args.command in words else []
        owner = parser if any(u in before for u in unknown) else args._commands[args.command]
        owner.error(f"unrecognized arguments: {' '.join(unknown)}")
    with warnings.catch_warnings(), _sigterm_as_exception():
        warnings.simplefilter("always", MimikaWarning)
        # numpy's floating-point RuntimeWarnings (overflow, invalid value) are not for users: the
        # checks that follow say what was wrong in one line (tests make numpy raise instead)
        warnings.filterwarnings("ignore", r"(invalid value|overflow|divide by zero|underflow) encountered", RuntimeWarning)
        warnings.showwarning = _warn_line(args.command)
        try:
            return int(args.func(args) or 0)
        except MimikaError as exc:
            sys.stderr.write(f"mimika {args.command}: error: {exc}\n")
            _junit_error(args, str(exc))
            return 2
        except BrokenPipeError as exc:
            if _stdout_closed():  # `mimika info take.c3d | head -1`: quiet, as a unix tool
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail again
                return 128 + 13  # killed by SIGPIPE, as the shell reports it
            sys.stderr.write(f"mimika {args.command}: error: {exc.strerror or exc} (a pipe to another program closed)\n")
            return 2
        except OSError as exc:  # unreadable or unwritable paths (missing, a directory, a file in the way, ...)
            # a failed rename names the temporary first and the real output second: say the output
            name = getattr(exc, "filename2", None) or getattr(exc, "filename", None) or ""
            if isinstance(exc, IsADirectoryError) and name:
                msg = f"{name}: expected a file, got a directory"
            else:
                msg = f"{exc.strerror or exc}{': ' + str(name) if name else ''}"
            sys.stderr.write(f"mimika {args.command}: error: {msg}\n")
            _junit_error(args, msg)
            return 2
        except KeyboardInterrupt:
            sys.stderr.write(f"mimika {args.command}: interrupted\n")
            return 130
        except _Terminated:
            sys.stderr.write(f"mimika {args.command}: terminated\n")
            return 128 + signal.SIGTERM
