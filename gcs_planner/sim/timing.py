"""Timing models: how long an autopilot really takes to fly a mission, and speeds that make it arrive on time.

The planner's own timing is geometric: the polyline's length over the commanded true airspeed.
An autopilot flies curves a little wide and loses a little airspeed in every bank, so a vehicle
with many turns arrives late (measured in ArduPlane SITL: up to 1.6 s over 230 s at 25 m/s,
docs/results.md). With a timing model the export flies every vehicle's items in the calibrated
fixed-wing model and scales its DO_CHANGE_SPEED until the model arrives at the planned time.

``arduplane``: the model of sim/model.py with ArduPlane's L1/waypoint logic and the two constants
fitted to ArduPlane 4.7 SITL tracks of ``missions/sitl4.geojson`` (roll response time constant
2.0 s, airspeed loss 0.35 per unit of load factor above 1), roll limit 65 deg (plane.parm),
and the autopilot's NAVL1_PERIOD / NAVL1_DAMPING / WP_RADIUS as given on the command line.
"""

from __future__ import annotations

import dataclasses

from ..errors import InfeasibleError
from ..items import MAV_CMD_DO_CHANGE_SPEED, VehicleMission
from ..scenario import Scenario
from .flight import in_scenario_wind, simulate_missions
from .model import AutopilotParams

TIMING_MODELS = ("geometric", "arduplane", "px4")
ARDUPLANE_ROLL_TIME_CONSTANT_S = 2.0
ARDUPLANE_TURN_SPEED_LOSS = 0.35
ARDUPLANE_ROLL_LIMIT_DEG = 65.0
ARDUPLANE_TRACKING_MARGIN_M = 10.0  # SITL flew <= 8.2 m off the planned track (missions/sitl4.geojson)
MAX_ITERATIONS = 6
TOLERANCE_S = 0.02


def arduplane_params(l1_period_s: float = 17.0, l1_damping: float = 0.75, wp_radius_m: float = 90.0
                     ) -> AutopilotParams:
    return AutopilotParams(l1_period_s=l1_period_s, l1_damping=l1_damping, wp_radius_m=wp_radius_m,
                           roll_time_constant_s=ARDUPLANE_ROLL_TIME_CONSTANT_S, roll_limit_deg=ARDUPLANE_ROLL_LIMIT_DEG,
                           turn_speed_loss=ARDUPLANE_TURN_SPEED_LOSS)


def px4_params() -> AutopilotParams:
    """The model's settings for PX4 (NPFG path following as shipped: NPFG_PERIOD 10, NAV_ACC_RAD 10), fitted
    to six 25 m/s flights of the SIH airplane in PX4 SITL (bench/bench_px4_flight.py): a 12 s guidance
    period and a faster roll response than ArduPlane's bring the model within 0.6 s of each of twelve
    vehicle flights (two runs of the six), where PX4 itself varies by up to 0.25 s between runs of the
    same plan."""
    return AutopilotParams(l1_period_s=12.0, l1_damping=0.7, wp_radius_m=10.0, roll_time_constant_s=0.25)


PX4_PERIOD_FACTOR = 1.2  # px4_params: a 12 s model period for PX4's NPFG_PERIOD 10


def model_params(model: str, nav_period_s: float, nav_damping: float, wp_radius_m: float,
                 roll_limit_deg: float | None = None) -> AutopilotParams:
    """The timing model ("arduplane" / "px4") with the autopilot's navigation period (NAVL1_PERIOD / NPFG_PERIOD),
    damping, waypoint radius (WP_RADIUS / NAV_ACC_RAD) and, when given, roll limit."""
    if model == "px4":
        p = dataclasses.replace(px4_params(), l1_period_s=PX4_PERIOD_FACTOR * nav_period_s, l1_damping=nav_damping,
                                wp_radius_m=wp_radius_m)
    else:
        p = arduplane_params(nav_period_s, nav_damping, wp_radius_m)
    return dataclasses.replace(p, roll_limit_deg=roll_limit_deg) if roll_limit_deg is not None else p


def _with_speed_factor(vm: VehicleMission, factor: float) -> VehicleMission:
    items = tuple(dataclasses.replace(it, param2=it.param2 * factor) if it.command == MAV_CMD_DO_CHANGE_SPEED else it
                  for it in vm.items)
    return dataclasses.replace(vm, items=items, commanded_speed_mps=vm.commanded_speed_mps * factor,
                               commanded_true_speed_mps=vm.commanded_true_speed_mps * factor)


def compensate(sc: Scenario, missions: list[VehicleMission], assigned: dict[str, str], params: AutopilotParams,
               paths: dict | None = None) -> tuple[list[VehicleMission], dict]:
    """Scale each vehicle's commanded speed until the model flies it to its target at the planned time.

    Returns the new missions and a report: per vehicle the geometric and the compensated speeds,
    the model's arrival before and after, and the model's largest cross-track distance.
    """
    params = in_scenario_wind(params, sc)  # the model flies in the scenario's wind
    planned = {vm.vehicle_id: vm.arrival_time_s for vm in missions}
    current = {vm.vehicle_id: vm for vm in missions}
    first: dict | None = None
    res = None
    for _ in range(MAX_ITERATIONS):
        res = simulate_missions(sc, {v: list(m.items) for v, m in current.items()}, assigned, params, planned, paths)
        per = res.doc["vehicles"]
        if first is None:
            first = {v: per[v]["flown_arrival_s"] for v in per}
        missing = [v for v in per if per[v]["flown_arrival_s"] is None]
        if missing:
            raise InfeasibleError(f"timing model: {', '.join(missing)} never reach their targets in the "
                                  "autopilot model; plan with --timing-model geometric and check the missions")
        worst = max(abs(per[v]["flown_arrival_s"] - planned[v]) for v in per)
        if worst <= TOLERANCE_S:
            break
        current = {v: _with_speed_factor(m, per[v]["flown_arrival_s"] / planned[v]) for v, m in current.items()}
    assert res is not None and first is not None
    per = res.doc["vehicles"]
    report = {"vehicles": {}}
    out = []
    for vm in missions:
        new = current[vm.vehicle_id]
        v = vm.vehicle_id
        report["vehicles"][v] = {
            "geometric_commanded_speed_mps": round(vm.commanded_speed_mps, 5),
            "commanded_speed_mps": round(new.commanded_speed_mps, 5),
            "speed_change_pct": round((new.commanded_speed_mps / vm.commanded_speed_mps - 1) * 100, 4),
            "model_arrival_geometric_s": first[v], "model_arrival_s": per[v]["flown_arrival_s"],
            "model_max_cross_track_m": per[v]["max_cross_track_m"]}
        vt = sc.vehicle(v).type
        lo, hi = vt.speed_mps * (1 - vt.speed_tolerance), vt.speed_mps * (1 + vt.speed_tolerance)
        warnings = list(new.warnings)
        if not lo <= new.commanded_true_speed_mps <= hi:
            warnings.append(f"{v}: the timing model's true airspeed {new.commanded_true_speed_mps:.2f} m/s is "
                            f"outside the speed window {lo:.2f}..{hi:.2f} m/s")
        out.append(dataclasses.replace(new, warnings=tuple(warnings)))
    report["model_min_separation_m"] = res.doc["fleet"]["min_separation_m"]
    return out, report
