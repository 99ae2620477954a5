"""How a command ended, and the one table from that to the process's exit code.

Every command returns a :class:`CommandResult`; every error raised on purpose carries an
:class:`Outcome` on its class (errors.py). :func:`exit_code` turns either into the exit code, so the
codes live in :data:`EXIT_CODES` and nowhere else. A worker thread that crashed is recorded as a
:class:`Crash` with its traceback; a result with a crash is an internal error (exit 1), whatever
else it says.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass
from enum import StrEnum


class Outcome(StrEnum):
    OK = "ok"
    INTERNAL = "internal error"
    INVALID_INPUT = "invalid input"
    INFEASIBLE = "infeasible, or a check failed"
    LINK = "link or transport failure"
    INTERRUPTED = "interrupted"
    TERMINATED = "terminated"


EXIT_CODES = {
    Outcome.OK: 0,
    Outcome.INTERNAL: 1,
    Outcome.INVALID_INPUT: 2,
    Outcome.INFEASIBLE: 3,
    Outcome.LINK: 4,
    Outcome.INTERRUPTED: 130,
    Outcome.TERMINATED: 143,
}


class Terminated(KeyboardInterrupt):
    """SIGTERM, where a command turns it into an orderly stop as it does Ctrl-C (exit 143 instead of 130)."""

    outcome = Outcome.TERMINATED


def terminate_as_interrupt() -> None:
    """From now on SIGTERM raises Terminated in this process's main thread. A process forked from it (a pool's
    worker, the network's builder) keeps SIGTERM's default: it is ended at once, as its parent means."""
    import os
    import signal

    owner = os.getpid()

    def on_sigterm(signum, frame):
        if os.getpid() != owner:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Terminated()

    signal.signal(signal.SIGTERM, on_sigterm)


def _exit_now(signum, frame):
    import os
    import signal

    os.write(2, b"terminated\n" if signum == signal.SIGTERM else b"interrupted\n")
    os._exit(EXIT_CODES[Outcome.TERMINATED if signum == signal.SIGTERM else Outcome.INTERRUPTED])


def exit_at_once_on_signals() -> None:
    """From now on SIGINT and SIGTERM end this process at once with 130 / 143, saying so on stderr: for a
    command's start-up (its modules loading, its command line and input files read), where nothing is written
    yet. Raised as an exception there, an interrupt can surface as something else: seen, numpy's C extensions
    failing to import (exit 1), and CPython ending a process that had handled the interrupt with SIGINT
    itself (exit -2) once the interrupt had passed through an import. :func:`interrupt_on_signals` ends this
    once the command begins its work."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _exit_now)


def exits_at_once_on_signals() -> bool:
    """:func:`exit_at_once_on_signals` is in force (this process's console start-up)."""
    import signal

    return signal.getsignal(signal.SIGINT) is _exit_now


def interrupt_on_signals() -> None:
    """From now on SIGINT raises KeyboardInterrupt and SIGTERM Terminated in the main thread: the command stops
    in order (what it wrote finished or removed, its report made)."""
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    terminate_as_interrupt()


def work_begins() -> None:
    """A command's work begins: the console start-up's handling (if in force) gives way to the orderly stop
    (:func:`interrupt_on_signals`); signal handlers set otherwise (a test's, a program's own) are left alone."""
    if exits_at_once_on_signals():
        interrupt_on_signals()


@dataclass(frozen=True, slots=True)
class Crash:
    """An exception that escaped a worker (a vehicle's upload, start or follower): a bug, kept whole."""

    where: str
    summary: str
    traceback: str

    @classmethod
    def of(cls, where: str, exc: BaseException) -> Crash:
        return cls(where, f"{type(exc).__name__}: {exc}",
                   "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))


@dataclass(frozen=True, slots=True)
class CommandResult:
    """What a command ended with: its outcome and any crashed workers (which make it an internal error)."""

    outcome: Outcome = Outcome.OK
    crashes: tuple[Crash, ...] = ()

    @classmethod
    def of(cls, ok: bool, failure: Outcome, crashes=()) -> CommandResult:
        """OK when ``ok``, else ``failure``; crashes given are kept (and decide the exit code)."""
        return cls(Outcome.OK if ok else failure, tuple(c for c in crashes if c is not None))


def exit_code(what: CommandResult | BaseException) -> int:
    """The process exit code of a command's result or of the exception that ended it."""
    if isinstance(what, CommandResult):
        return EXIT_CODES[Outcome.INTERNAL if what.crashes else what.outcome]
    if isinstance(what, Terminated):
        return EXIT_CODES[Outcome.TERMINATED]
    if isinstance(what, KeyboardInterrupt):
        return EXIT_CODES[Outcome.INTERRUPTED]
    outcome = getattr(type(what), "outcome", None)  # errors.py's classes name theirs; anything else is a bug
    return EXIT_CODES[outcome if isinstance(outcome, Outcome) else Outcome.INTERNAL]
