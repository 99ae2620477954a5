"""One error tree for the whole package; every message names what is wrong and where."""

from __future__ import annotations

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_INVALID_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_LINK = 4


class GcsPlannerError(Exception):
    """Root of all errors raised on purpose by gcs_planner."""

    exit_code = EXIT_INTERNAL


class ScenarioError(GcsPlannerError):
    """The scenario file is invalid. ``problems`` lists every problem found in the file."""

    exit_code = EXIT_INVALID_INPUT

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

    exit_code = EXIT_INFEASIBLE

    def __init__(self, message: str, attempts: list[dict] | None = None) -> None:
        super().__init__(message)
        self.attempts = attempts or []


class MissionFormatError(GcsPlannerError):
    """A mission file (.plan / .waypoints) cannot be read; names the line or item."""

    exit_code = EXIT_INVALID_INPUT


class VerificationError(GcsPlannerError):
    """Exported missions do not match the plan or the scenario."""

    exit_code = EXIT_INFEASIBLE


class LinkError(GcsPlannerError):
    """A MAVLink link or mission transfer failed."""

    exit_code = EXIT_LINK
