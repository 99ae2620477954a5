"""`upload`'s check of the parameters a plan's timing was made for (`plan --params`): which differ on the vehicle,
and what each difference does to the arrival by the timing model (the vehicle's own items flown in the
scenario's wind with the planned values and with the vehicle's)."""

from __future__ import annotations

import dataclasses

from .items import MAV_CMD_DO_CHANGE_SPEED, MissionItem
from .sim.timing import PX4_PERIOD_FACTOR

# parameter -> (AutopilotParams field, factor from the parameter to the model's value)
MODEL_FIELDS = {"NAVL1_PERIOD": ("l1_period_s", 1.0), "NAVL1_DAMPING": ("l1_damping", 1.0),
                "WP_RADIUS": ("wp_radius_m", 1.0), "ROLL_LIMIT_DEG": ("roll_limit_deg", 1.0),
                "LIM_ROLL_CD": ("roll_limit_deg", 0.01),
                "NPFG_PERIOD": ("l1_period_s", PX4_PERIOD_FACTOR), "NPFG_DAMPING": ("l1_damping", 1.0),
                "NAV_ACC_RAD": ("wp_radius_m", 1.0), "FW_R_LIM": ("roll_limit_deg", 1.0)}
AIRSPEED_LIMITS = {"AIRSPEED_MIN": -1, "ARSPD_FBW_MIN": -1, "FW_AIRSPD_MIN": -1,
                   "AIRSPEED_MAX": 1, "ARSPD_FBW_MAX": 1, "FW_AIRSPD_MAX": 1}
REL_TOL = 1e-4  # a float32 parameter read back equals its planned value this closely


def differs(planned: float, actual: float) -> bool:
    return abs(actual - planned) > REL_TOL * max(1.0, abs(planned))


def model_params(summary: dict):
    """The timing model's AutopilotParams the plan was made with (summary.json timing_model)."""
    from .sim.timing import model_params as params_of

    tm = summary.get("timing_model") or {}
    if tm.get("model") not in ("arduplane", "px4"):
        return None
    return params_of(tm["model"], tm["l1_period_s"], tm["l1_damping"], tm["wp_radius_m"], tm.get("roll_limit_deg"))


def arrival_change_s(sc, summary: dict, vid: str, items: list[MissionItem], changes: dict[str, float]) -> float | None:
    """How much later (s) the vehicle arrives by the timing model with the vehicle's values of ``changes``
    (parameter -> value) than with the plan's; None when the plan has no timing model or it cannot tell."""
    from .sim.flight import in_scenario_wind, simulate_missions

    base = model_params(summary)
    if base is None:
        return None
    base = in_scenario_wind(base, sc)
    new, its = base, list(items)
    for name, value in changes.items():
        if name in MODEL_FIELDS:
            f, k = MODEL_FIELDS[name]
            new = dataclasses.replace(new, **{f: value * k})
        elif name in AIRSPEED_LIMITS:  # the autopilot keeps a commanded airspeed inside its limits
            side = AIRSPEED_LIMITS[name]
            its = [dataclasses.replace(it, param2=(min(it.param2, value) if side > 0 else max(it.param2, value)))
                   if it.command == MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0 else it for it in its]
    target = {vid: summary["vehicles"][vid]["target"]}

    def arrival(p, its_):
        r = simulate_missions(sc, {vid: its_}, target, p).doc["vehicles"][vid]["flown_arrival_s"]
        return r

    a0, a1 = arrival(base, list(items)), arrival(new, its)
    if a0 is None or a1 is None:
        return None
    return a1 - a0


def check_vehicle(read, planned: dict[str, float]) -> dict[str, tuple[float, float | None]]:
    """``read(name)`` -> the vehicle's value (None: no answer): every planned parameter that differs or could not
    be read, name -> (planned, actual)."""
    out = {}
    for name, want in planned.items():
        got = read(name)
        if got is None or differs(want, got):
            out[name] = (want, got)
    return out
