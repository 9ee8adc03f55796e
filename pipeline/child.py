"""A function run in a child process of its own, so that the memory it takes is returned when it ends.

`run_in_child(function, *args)` starts a fresh interpreter (not a fork: this process's threads and locks
stay behind), hands it the function and its arguments (pickled: a module-level function or a
`functools.partial` of one) and returns its result (made JSON-able there), or raises its exception here:

- an error raised on purpose (`BtfdomeError`), the file system's (`OSError`) and `MemoryError` come back
  as they were, so the command line prints the same one line and exits 2; a zarr store's own exception
  comes back as the command line's one line for a damaged store; any other exception (a bug) comes back
  with the child's traceback as a note.
- Ctrl-C: the child has a session of its own, so the terminal's SIGINT reaches this process only, which
  passes each SIGINT (and a SIGTERM, which the command line turns into Ctrl-C) on to the child as one
  SIGINT, waits for the child to clean up, and then raises here as the signal would have.
- the child dies with this process (Linux: `PR_SET_PDEATHSIG`), so a killed run leaves no orphan working
  in its folder; a child that dies without an answer (killed, out of memory) is a one-line error.
"""

import logging
import os
import pickle
import signal
import subprocess
import sys
import threading
import traceback
from pathlib import Path

from btfcore.errors import BtfdomeError, FormatError, damaged_store_message, settle_abandoned_reads
from btfcore.jsonable import jsonable

__all__ = ["run_in_child"]

#: Where `pipeline` is imported from: the child finds this very code even where it is not installed.
_ROOT = str(Path(__file__).resolve().parents[1])
_BOOT = "from pipeline.child import _child_main; _child_main()"
#: Exceptions that come back as they are: the command line has a one-line message for each.
_AS_THEY_ARE = (BtfdomeError, OSError, MemoryError, KeyboardInterrupt)
_FORWARDED = (signal.SIGINT, signal.SIGTERM)
_PR_SET_PDEATHSIG = 1


def run_in_child(function, *args):
    """`function(*args)` in a child process; returns its result (JSON-able) or raises its exception."""
    setup = pickle.dumps((list(sys.path), _logging_setup()))
    work = pickle.dumps((function, args))
    read_fd, write_fd = os.pipe()
    path = os.pathsep.join(p for p in (_ROOT, os.environ.get("PYTHONPATH")) if p)
    # forwarding from before the child starts: a Ctrl-C meanwhile cannot leave it running unwaited; the
    # child starts with SIGINT blocked (the mask is inherited) and takes it once its work is in hand
    with _ForwardingSignals() as forwarding, os.fdopen(read_fd, "rb") as answers:
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            child = subprocess.Popen(
                [sys.executable, "-c", _BOOT, str(write_fd), str(os.getpid())],
                stdin=subprocess.PIPE,
                pass_fds=(write_fd,),
                start_new_session=True,
                env={**os.environ, "PYTHONPATH": path},
            )
        finally:
            os.close(write_fd)
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        forwarding.child = child
        if forwarding.received:
            child.send_signal(signal.SIGINT)  # it came before the child was there to pass it on to
        try:
            child.stdin.write(setup + work)
            child.stdin.close()
        except BrokenPipeError:
            pass  # the child ended before reading: its exit status says why
        answer = answers.read()
        child.wait()
    if forwarding.received:
        forwarding.received[0]()  # the signal's own handler, now that the child has cleaned up
    if not answer:
        how = f"was killed by {signal.Signals(-child.returncode).name}" if child.returncode < 0 else "ended"
        raise BtfdomeError(
            f"{_name(function)}: its process {how} without an answer (out of memory? see the system log); "
            "run again to redo it"
        )
    status, value, text = pickle.loads(answer)
    if status == "ok":
        return value
    if not isinstance(value, _AS_THEY_ARE):
        value.add_note(f"in the child process:\n{text}")
    raise value


def _name(function):
    return getattr(getattr(function, "func", function), "__qualname__", repr(function))


class _ForwardingSignals:
    """While in use, SIGINT and a SIGTERM with a Python handler are passed on to `child` (once set) as
    SIGINT; `received` gets the first such signal's own handler (a call that raises as the signal would)."""

    def __init__(self):
        self.child = None
        self.previous = {}
        self.received = []

    def _forward(self, signum, frame):
        if not self.received:
            previous = self.previous[signum]
            self.received.append(lambda: previous(signum, None))
        if self.child is not None and self.child.poll() is None:
            self.child.send_signal(signal.SIGINT)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():  # only it may set signal handlers
            for signum in _FORWARDED:
                if callable(signal.getsignal(signum)):
                    self.previous[signum] = signal.signal(signum, self._forward)
        return self

    def __exit__(self, *exc):
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)


def _logging_setup():
    """The package loggers' levels and stderr formats here, for the child to print as this process does."""
    setup = []
    for name, logger in logging.root.manager.loggerDict.items():
        if "." in name or not isinstance(logger, logging.Logger) or not logger.handlers:
            continue
        formats = [
            h.formatter._fmt if h.formatter else None for h in logger.handlers if isinstance(h, logging.StreamHandler)
        ]
        setup.append((name, logger.level, formats))
    return setup


def _child_main():
    write_fd, parent = int(sys.argv[1]), int(sys.argv[2])
    _die_with_parent(parent)
    stdin = sys.stdin.buffer
    sys.path[:], loggers = pickle.load(stdin)
    for name, level, formats in loggers:
        logger = logging.getLogger(name)
        logger.setLevel(level)
        for fmt in formats:
            handler = logging.StreamHandler()
            handler.setFormatter(logging.Formatter(fmt))
            logger.addHandler(handler)
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # a Ctrl-C during the start-up counts now
        function, args = pickle.load(stdin)
        answer = pickle.dumps(("ok", jsonable(function(*args)), None))
    except BaseException as e:  # everything, KeyboardInterrupt and SystemExit too, goes back to the parent
        answer = pickle.dumps(("error", _portable(e), traceback.format_exc()))
        settle_abandoned_reads()
    with os.fdopen(write_fd, "wb") as out:
        out.write(answer)


def _die_with_parent(parent):
    """SIGKILL this process when its parent dies (Linux), and end now if it already has."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


def _portable(e):
    """`e`, or an exception that pickles and says the same (see the module's docstring)."""
    if isinstance(e, KeyboardInterrupt):
        return KeyboardInterrupt()
    damaged = None if isinstance(e, _AS_THEY_ARE) else damaged_store_message(e)
    if damaged and not os.environ.get("BTFDOME_DEBUG"):
        return FormatError(damaged)
    try:
        back = pickle.loads(pickle.dumps(e))
        if type(back) is type(e) and str(back) == str(e):
            return e
    except Exception:
        pass
    return RuntimeError(f"{type(e).__name__}: {e}")
