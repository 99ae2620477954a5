"""`fly`'s journal read back: the followed vehicles' states as the journal's runs left them, for the report
(fly.json and fly.html are written from the journal, at the end of a run or by `fly --report`) and for
`fly --resume` (each vehicle's clock, progress and state where a killed run left it)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..fly import PlannedTrack, WindEstimate
from ..journal import runs_of
from .follow import TIME_FIELDS, FollowState, VehicleFollow

FLOWN_STEP_S = 0.25  # fleet seconds between the flown track's samples, as the live follower keeps them


@dataclass
class ReplayClock:
    """The mission clock of a replayed flight on the fleet-clock base ``u0`` (Unix s) and ``factor``."""

    u0: float
    factor: float
    start: float | None = None
    started_by: str = ""

    def to_unix(self, t: float) -> float:
        return self.u0 + t / self.factor

    def of_unix(self, u: float) -> float:
        return (u - self.u0) * self.factor


@dataclass
class Replay:
    states: dict[str, VehicleFollow]
    clock: ReplayClock
    runs: list[dict] = field(default_factory=list)  # one per run: run, resume, from_s, to_s, end
    gaps: list[dict] = field(default_factory=list)  # between runs: from_s, to_s, length_s (mission clock)
    min_pred: list = field(default_factory=lambda: [float("inf"), None])
    ops: list[dict] = field(default_factory=list)  # the operator's actions and their answers
    resume: dict[str, dict] = field(default_factory=dict)  # vehicle -> resume_point
    notes: list[str] = field(default_factory=list)


def replay(recs: list[dict], tracks: dict[str, PlannedTrack], planned_wind_xy, base_u0: float | None = None) -> Replay:
    """Replay the journal ``recs`` (every run of one flight) onto fresh VehicleFollow states of ``tracks``; fleet
    times on the base ``base_u0`` (Unix s; default: the first run's zero)."""
    runs = runs_of(recs)
    if not runs:
        raise ValueError("the journal has no run")
    factor = float(runs[0][0]["factor"])
    base = float(runs[0][0]["u0"] if base_u0 is None else base_u0)
    clock = ReplayClock(base, factor)
    states = {v: VehicleFollow(vid=v, url="", track=tr) for v, tr in tracks.items()}
    for st in states.values():
        st.wind = WindEstimate(planned_wind_xy)
    out = Replay(states, clock)
    last: dict[str, dict] = {}  # vehicle -> its resume point so far
    for run in runs:
        head = run[0]
        shift = (float(head["u0"]) - base) * factor  # this run's fleet time -> the base's
        times = []
        end = None
        for r in run[1:]:
            k, v = r["k"], r.get("v")
            st = states.get(v) if v is not None else None
            if "t" in r and r["t"] is not None:
                times.append(r["t"] + shift)
            elif "u" in r:
                times.append(clock.of_unix(r["u"]))
            if k == "clock":
                if clock.start is None:
                    clock.start, clock.started_by = clock.of_unix(r["start_unix"]), r["by"]
            elif k == "end":
                end = r.get("reason")
            elif k == "pred":
                if r["sep"] is not None and r["sep"] < out.min_pred[0]:
                    out.min_pred[:] = [r["sep"], tuple(r["pair"])]
            elif k in ("op", "op_sent", "op_ack"):
                out.ops.append({"at_s": None, **{x: r.get(x) for x in ("k", "action", "v", "by", "result", "code")},
                                "_t": clock.of_unix(r["u"])})
            elif st is None:
                continue
            elif k == "fix":
                t = r["t"] + shift
                st.samples += 1
                st.xy, st.t, st.s, st.gs, st.eas, st.alt_m = np.array([r["x"], r["y"]]), t, r["s"], r["gs"], \
                    r.get("eas"), r.get("z")
                if not st.flown or t - st.flown[-1][0] >= FLOWN_STEP_S:
                    z = r.get("z")
                    st.flown.append((t, r["x"], r["y"], float("nan") if z is None else z))
                p = last.setdefault(v, {})
                p.update(t=t, u=r["u"], tv=r["tv"], xy=[r["x"], r["y"]])
            elif k == "set":
                f, val = r["f"], r["val"]
                if f in TIME_FIELDS and val is not None:
                    val = val + shift
                elif f == "status":
                    val = FollowState(val)
                elif f == "window_eas" and val is not None:
                    val = tuple(val)
                setattr(st, f, val)
            elif k == "cmd":
                rec = {"t_s": r["t"] + shift, "eas_mps": r["eas"], "tas_mps": r["tas"], "result": "sent",
                       "run": head["run"]}
                if r.get("note"):
                    rec["note"] = r["note"]
                # a resumed run goes on with the killed run's list: its indices are the flight's
                st.commands.append(rec)
            elif k == "ack":
                i = r["i"]
                if 0 <= i < len(st.commands):
                    c = st.commands[i]
                    c["result"] = r["result"]
                    if r.get("code") is not None:
                        c["result_code"] = r["code"]
                    if r.get("late"):
                        c["late"] = True
            elif k == "vclock":
                st.clock_rate, st.clock_windows = r.get("rate"), int(r.get("windows") or 1)
                p = last.setdefault(v, {})
                p.update(off=r["off"] + shift if r.get("off") is not None else None, rate=r.get("rate"))
            elif k == "reboot":
                last.setdefault(v, {}).update(off=None)
                out.notes.append(f"{v} rebooted (its clock went from {r['tv_before']:.1f} s to {r['tv_after']:.1f} s)")
            elif k == "wind":
                st.wind.w = np.asarray(r["w"], float)
                st.wind.source = r.get("src") or "estimate"
            elif k == "mode":
                st.mode = r["mode"]
        out.runs.append({"run": head["run"], "resume": head.get("resume"), "pid": head.get("pid"),
                         "from_fleet_s": min(times) if times else clock.of_unix(head["u"]),
                         "to_fleet_s": max(times) if times else clock.of_unix(head["u"]),
                         "end": end or "killed (no end record)"})
    for a, b in zip(out.runs[:-1], out.runs[1:]):
        out.gaps.append({"from_fleet_s": a["to_fleet_s"], "to_fleet_s": b["from_fleet_s"],
                         "length_s": round(b["from_fleet_s"] - a["to_fleet_s"], 3)})
    for v, p in last.items():
        if "t" in p:
            out.resume[v] = {"t": p["t"], "u": p["u"], "tv": p["tv"], "xy": p["xy"], "off": p.get("off"),
                             "rate": p.get("rate")}
    for op in out.ops:
        op["at_s"] = None if clock.start is None else round(op.pop("_t") - clock.start, 3)
        op.pop("_t", None)
    return out


def rebase(rp: Replay, u0: float) -> None:
    """Move a replay's fleet times onto the base ``u0`` (a resumed run's own fleet clock)."""
    shift = (rp.clock.u0 - u0) * rp.clock.factor
    rp.clock.u0 = u0
    if rp.clock.start is not None:
        rp.clock.start += shift
    for st in rp.states.values():
        for f in ("release_t", "arrival_t", "t"):
            if getattr(st, f) is not None:
                object.__setattr__(st, f, getattr(st, f) + shift)
        st.flown = [(t + shift, *rest) for t, *rest in st.flown]
        for c in st.commands:
            c["t_s"] += shift
    for p in rp.resume.values():
        p["t"] += shift
        if p.get("off") is not None:
            p["off"] += shift
