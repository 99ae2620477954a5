"""gcs-planner: coordinated MAVLink missions for fleets of fixed-wing UAVs.

Python API in three lines::

    from gcs_planner import load_scenario, plan_mission, export_plan
    plan = plan_mission(load_scenario("missions/fig6.geojson"))
    export_plan(plan, "out/fig6")
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from .errors import GcsPlannerError, InfeasibleError, LinkError, MissionFormatError, ScenarioError

if TYPE_CHECKING:
    from .coordinate import FleetPlan
    from .scenario import Scenario

# the scenario's names are imported on first use (PEP 562): importing the package, as every command line
# does first, then loads no third-party library, so that cli/startup.py can defer what they import
_FROM_SCENARIO = ("Scenario", "load_scenario", "parse_scenario")

__version__ = "0.1.0"

__all__ = [
    "GcsPlannerError", "InfeasibleError", "LinkError", "MissionFormatError", "ScenarioError", "Scenario",
    "load_scenario", "parse_scenario", "plan_mission", "export_plan", "__version__",
]


def plan_mission(scenario: Scenario, **kwargs) -> FleetPlan:
    """Plan a scenario (see :func:`gcs_planner.coordinate.plan_mission`)."""
    from .coordinate import plan_mission as _plan

    return _plan(scenario, **kwargs)


def export_plan(plan: FleetPlan, out_dir: str | os.PathLike, **options) -> dict:
    """Write a fleet plan's files into ``out_dir`` (see :func:`gcs_planner.export.export_plan`); ``options``
    are the fields of :class:`gcs_planner.export.ExportOptions` (``plots=False``, ``firmware="px4"``, ...)."""
    from .export import ExportOptions
    from .export import export_plan as _export

    return _export(plan, out_dir, ExportOptions(**options))


def __getattr__(name: str):
    if name in _FROM_SCENARIO:
        from . import scenario

        return getattr(scenario, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_FROM_SCENARIO))
