"""One error tree for the whole package; every message names what is wrong and where.

The class decides the outcome (``outcome``, and from it outcome.EXIT_CODES the exit code,
``exit_code``); nothing sets it on an instance. A link failure says whether trying the whole transfer
again can help (``retryable``).

    GcsPlannerError (1: a bug if it reaches the user)
    ├── InternalError (1)       a check of the project's own work failed: a bug, reported as one
    ├── InvalidInputError (2)
    │   ├── UsageError          the command line: a bad option value, a missing or wrong directory
    │   ├── ScenarioError       the scenario file (every problem listed)
    │   ├── MissionFormatError  a .plan / .waypoints file
    │   ├── KeyFileError        a signing key file
    │   └── ManifestError       a planned directory that does not match its manifest.json (manifest.py)
    ├── InfeasibleError (3)     no coordinated plan, or the timing model cannot make one fly on time
    ├── VerificationError (3)   exported files fail their checks
    └── LinkError (4)           a MAVLink link or vehicle
        └── MissionTransferError    a mission transfer (mavlink/protocol.py); .code, .retryable
            └── ReadbackMismatch    the vehicle holds something else than what was sent
"""

from __future__ import annotations

from .outcome import EXIT_CODES, Outcome


class GcsPlannerError(Exception):
    """Root of all errors raised on purpose by gcs_planner."""

    outcome = Outcome.INTERNAL

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[type(self).outcome]


class InternalError(GcsPlannerError):
    """The project's own check of its work failed (e.g. planned files failing verify's checks): a bug."""


class InvalidInputError(GcsPlannerError):
    """Something the user gave is wrong (exit 2); the message names it."""

    outcome = Outcome.INVALID_INPUT


class UsageError(InvalidInputError):
    """A command-line value or a directory given on the command line is wrong."""


class KeyFileError(InvalidInputError):
    """A MAVLink signing key file is not 32 bytes (or 64 hex digits)."""


class ScenarioError(InvalidInputError):
    """The scenario file is invalid. ``problems`` lists every problem found in the file."""

    def __init__(self, problems: list[str] | str, source: str | None = None) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        head = f"{source}: " if source else ""
        if len(self.problems) == 1:
            msg = head + self.problems[0]
        else:
            msg = head + f"{len(self.problems)} problems:\n" + "\n".join("  - " + p for p in self.problems)
        super().__init__(msg)


class InfeasibleError(GcsPlannerError):
    """The mission cannot be planned; the message says why and what to change."""

    outcome = Outcome.INFEASIBLE

    def __init__(self, message: str, attempts: list[dict] | None = None) -> None:
        super().__init__(message)
        self.attempts = attempts or []


class MissionFormatError(InvalidInputError):
    """A mission file (.plan / .waypoints) cannot be read; names the line or item."""


class VerificationError(GcsPlannerError):
    """Exported missions do not match the plan or the scenario."""

    outcome = Outcome.INFEASIBLE


class LinkError(GcsPlannerError):
    """A MAVLink link or mission transfer failed; ``retryable``: another whole attempt may succeed."""

    outcome = Outcome.LINK
    retryable = True
