"""The `btfdome` command: one subcommand per stage, `main(argv) -> int`.

Every subcommand prints a human summary on stdout (or one JSON object with
`--json`), progress bars on stderr, and exits 0 on success or 2 with one
line on stderr when the input is wrong.
"""

import argparse
import errno
import json
import logging
import os
import re
import signal
import sys
import threading
from pathlib import Path

from btfcore import __version__
from btfcore.errors import BtfdomeError, damaged_store_message, settle_abandoned_reads
from btfcore.jsonable import jsonable
from btfcore.storage import check_output_is_not_an_input, check_output_is_not_inside_a_store, final_path
from pipeline.commands import COMMANDS, command
from pipeline.commands.common import add_verbose

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 2, 130
#: The reader of standard output went away (`btfdome info X | head`): the shell's status of a command that
#: SIGPIPE ended, 128 + 13, without a traceback (the command's work is done; only its report was cut).
EXIT_BROKEN_PIPE = 141


class _UsageError(Exception):
    def __init__(self, prog, message):
        super().__init__(f"{prog}: error: {message} (see {prog} --help)")


class _Parser(argparse.ArgumentParser):
    """An argparse parser that reports usage errors as one line, through `main`."""

    def error(self, message):
        option = re.fullmatch(r"argument (--[\w-]+).*: expected one argument", message)
        if option:  # argparse takes a value such as -1,0 for an option of its own
            message += f"; a value that begins with '-' is written {option[1]}=VALUE"
        raise _UsageError(self.prog, message)

    def parse_args(self, args=None, namespace=None):
        # argparse reports arguments no parser took on the main parser ("see btfdome --help"); the
        # subcommand's help is the one that lists the options it takes
        args, extras = self.parse_known_args(args, namespace)
        if extras:
            command = getattr(args, "command", None)
            prog = f"{self.prog} {command}" if command else self.prog
            raise _UsageError(prog, f"unrecognized arguments: {' '.join(extras)}")
        return args


def build_parser(argv=None):
    """The parser of every subcommand; with `argv` (the arguments it will parse) that name one, of that one only
    (a command then imports its own libraries alone; `--help` before the command still lists them all)."""
    parser = _Parser(
        prog="btfdome",
        description="From the measurement dome to a finished BTF.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"btfdome {__version__}")
    add_verbose(parser, 0)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in _commands_to_build(argv):
        module = command(name)
        p = sub.add_parser(
            name,
            help=module.HELP,
            description=module.HELP,
            epilog=module.EXAMPLES,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.add_argument("--json", action="store_true", help="print one JSON object with the results on stdout")
        add_verbose(p)
        # the positional arguments are the command's inputs, which --out --overwrite must never replace
        p.set_defaults(run=module.run, _input_args=[a.dest for a in p._actions if not a.option_strings])
    return parser


def _commands_to_build(argv):
    """The subcommand the arguments name (the first that is no option), or all of them."""
    for arg in argv or ():
        if arg in ("-h", "--help", "--version"):
            break
        if not arg.startswith("-"):
            return [arg] if arg in COMMANDS else COMMANDS
    return COMMANDS


#: The packages whose module loggers (`logging.getLogger(__name__)`) the command line shows.
_LOGGED_PACKAGES = ("btfcore", "acquisition", "calibration", "reprojection", "synthesis", "simulators", "pipeline")


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever `sys.stderr` is at the time of each message (it may be replaced between commands)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


_HANDLER = _StderrHandler()
_HANDLER.setFormatter(logging.Formatter("btfdome: %(levelname)s: %(name)s: %(message)s"))


def _configure_logging(verbosity):
    """btfdome's loggers print to stderr: warnings always, info with -v, debug with -vv."""
    level = {0: logging.WARNING, 1: logging.INFO}.get(verbosity, logging.DEBUG)
    for name in _LOGGED_PACKAGES:
        logger = logging.getLogger(name)
        logger.setLevel(level)
        if _HANDLER not in logger.handlers:
            logger.addHandler(_HANDLER)


def main(argv=None):
    """Run the command line; returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        print(e, file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    _configure_logging(args.verbose)
    handling_sigterm = _main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if handling_sigterm else None
    try:
        if getattr(args, "out", None):
            check_output_is_not_inside_a_store(args.out, _inputs(args))
        if getattr(args, "overwrite", False) and getattr(args, "out", None):
            check_output_is_not_an_input(args.out, _inputs(args))
        result, summary = args.run(args)
    except BtfdomeError as e:
        return _fail(args, e)
    except BrokenPipeError:
        return _stdout_gone()
    except KeyboardInterrupt:
        kept = getattr(command(args.command), "INTERRUPTED", "no partial output was left behind")
        print(f"btfdome {args.command}: interrupted; {kept}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as e:  # the file system's word: no space, no permission, a path that cannot be made
        return _fail(args, _os_error_message(args, e))
    except MemoryError:
        return _fail(
            args, "not enough memory for this input; give a smaller size or region, or use a machine with more memory"
        )
    except Exception as e:
        # a damaged store: one line, exit 2 (with the environment variable BTFDOME_DEBUG set, the traceback)
        message = damaged_store_message(e)
        if message is None or os.environ.get("BTFDOME_DEBUG"):
            raise
        settle_abandoned_reads()
        return _fail(args, message)
    finally:
        if handling_sigterm:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
    try:
        print(json.dumps(jsonable(result)) if args.json else summary, flush=True)
    except BrokenPipeError:
        return _stdout_gone()
    return EXIT_OK


def _stdout_gone():
    """Standard output's reader has closed it: point stdout at /dev/null (so that the interpreter's last
    flush at exit raises nothing) and return EXIT_BROKEN_PIPE."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return EXIT_BROKEN_PIPE


def _inputs(args):
    """{argument name: path} of the command's positional arguments (one entry per path of a list)."""
    inputs = {}
    for name in args._input_args:
        value = getattr(args, name, None)
        for i, v in enumerate(value if isinstance(value, list) else [value]):
            if isinstance(v, str):
                inputs[name if not isinstance(value, list) else f"{name} {i + 1}"] = v
    return inputs


#: What to do when the file system refuses to write an output, by errno.
_WRITE_ADVICE = {
    errno.ENOSPC: "free some space or choose an {option} on another disk",
    errno.EDQUOT: "free some of your quota or choose an {option} on another disk",
    errno.EFBIG: "the file system limits the size of a file; choose an {option} on another file system",
}


def _os_error_message(args, e):
    """The one line for an OSError: when it concerns the command's output (also through the temporary it is
    written to first), `cannot write OUT (reason): what to do`, naming the user's own path; else the
    file system's reason and the paths (temporaries named as the outputs they become)."""
    names = [final_path(os.fsdecode(f)) for f in (e.filename, e.filename2) if f is not None and not isinstance(f, int)]
    reason = e.strerror or str(e)
    for option in ("out", "export"):
        out = getattr(args, option, None)
        # a full disk at a flush or write names no file: the output is what was being written
        if isinstance(out, str) and (any(_inside(n, out) for n in names) or not names and e.errno in _WRITE_ADVICE):
            advice = _WRITE_ADVICE.get(e.errno, "choose an {option} in a folder you can write to")
            return f"cannot write {out} ({reason}): {advice.format(option='--' + option)}"
    return reason + (f": {' -> '.join(str(n) for n in names)}" if names else "")


def _inside(path, folder):
    """Whether `path` is `folder` or lies in it (as the paths are written, relative to the current folder)."""
    return Path(os.path.abspath(path)).is_relative_to(os.path.abspath(folder))


def _fail(args, message):
    print(f"btfdome {args.command}: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _terminate(signum, frame):
    """SIGTERM (a scheduler or `kill`) ends a command as Ctrl-C does: partial outputs are removed."""
    raise KeyboardInterrupt


def _main_thread():
    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())
