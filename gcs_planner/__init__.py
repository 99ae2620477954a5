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
from .scenario import Scenario, load_scenario, parse_scenario

if TYPE_CHECKING:
    from .coordinate import FleetPlan

__version__ = "0.1.0"

__all__ = [
    "GcsPlannerError", "InfeasibleError", "LinkError", "MissionFormatError", "ScenarioError", "Scenario",
    "load_scenario", "parse_scenario", "plan_mission", "export_plan", "__version__",
]


def plan_mission(scenario: Scenario, **kwargs) -> FleetPlan:
    """Plan a scenario (see :func:`gcs_planner.coordinate.plan_mission`)."""
    from .coordinate import plan_mission as _plan

    return _plan(scenario, **kwargs)


def export_plan(plan: FleetPlan, out_dir: str | os.PathLike, **kwargs) -> dict:
    """Write a fleet plan's files into ``out_dir`` (see :func:`gcs_planner.export.export_plan`)."""
    from .export import export_plan as _export

    return _export(plan, out_dir, **kwargs)
