"""Mission assurance studies (``gcs-planner assess``): how likely a plan directory's missions arrive on time
and stay apart when the wind, the releases and the aircraft are not what the plan assumed.

A study is ``runs`` independent flights of the whole fleet in the fixed-wing model (sim/model.py), each
with its own dispersion drawn from ``numpy.random.default_rng([seed, run])``: the same run index gives the
same flight whatever the engine, the chunking or the number of workers. The runs of a chunk fly side by
side in one FleetSim (aircraft ``r * V + i`` is vehicle i of the chunk's run r). Each is flown open loop
(the mission's own speeds) and with `fly`'s controller (control.py: the same decision code as the
command), fed the simulated telemetry at ``telemetry_hz`` with ``latency_s`` each way.

What a run's dispersion means (all independent, Gaussian):

- wind error: the true wind is the plan's plus a constant vector (``wind_sigma_mps`` per component), plus
  gusts: a first-order Gauss-Markov process per component (``gust_sigma_mps``, time constant
  ``gust_tau_s``), the same over the whole area.
- release error: each aircraft crosses its release point ``release_sigma_s`` x N(0, 1) seconds late
  against the mission clock (early when negative), clipped to +-RELEASE_CLIP sigma.
- airspeed bias: each aircraft truly flies ``(1 + airspeed_bias_sigma x N(0, 1))`` x the airspeed it
  reports and is commanded (a miscalibrated airspeed sensor).
- tracking error: the autopilot's airspeed wanders around the command by a Gauss-Markov process
  (``tracking_sigma_mps``, ``tracking_tau_s``), seen in its telemetry.

The mission clock is the planned one (``fly --start-time``): an aircraft released late is late against it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import control
from .fly import ARRIVAL_PROGRESS_M, COMMAND_INTERVAL_S, DEADBAND_MPS, WIND_TIME_CONSTANT_S

RELEASE_CLIP = 5.0  # release errors beyond this many sigma are clipped (the simulation starts that early)
NOISE_DT_S = 0.5  # gusts and tracking errors are drawn at this step and held in between
RECORD_DT_S = 0.25  # separation is measured at this step
MODES = ("open_loop", "with_fly")
SHORT_CHECK_S = 60.0  # a run is "window short" when fly's decision this long before the arrival is at a window end


@dataclass(frozen=True, slots=True, kw_only=True)
class Dispersion:
    wind_sigma_mps: float = 0.0
    gust_sigma_mps: float = 0.0
    gust_tau_s: float = 20.0
    release_sigma_s: float = 0.0
    airspeed_bias_sigma: float = 0.0
    tracking_sigma_mps: float = 0.0
    tracking_tau_s: float = 10.0

    def check(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{f.name} must be a finite number >= 0 (got {v})")
        if self.gust_tau_s <= 0 or self.tracking_tau_s <= 0:
            raise ValueError("gust_tau_s and tracking_tau_s must be > 0")
        if self.airspeed_bias_sigma >= 0.2:
            raise ValueError(f"airspeed_bias_sigma is a fraction of the airspeed: {self.airspeed_bias_sigma} is not "
                             "a plausible sensor bias (< 0.2)")


@dataclass(frozen=True, slots=True, kw_only=True)
class StudySpec:
    """Everything a worker needs, with the plan directory's files as text (workers need not share a disk)."""

    files: dict  # name -> text: scenario.geojson, summary.json, paths.geojson, VID.plan
    dispersion: Dispersion
    seed: int
    telemetry_hz: float = 10.0
    latency_s: float = 0.1
    tolerance_s: float = 0.5
    autopilot: str = "ardupilot"

    def key(self) -> str:
        h = hashlib.sha256(json.dumps(self.files, sort_keys=True).encode())
        h.update(repr((self.dispersion, self.seed, self.telemetry_hz, self.latency_s, self.tolerance_s,
                       self.autopilot)).encode())
        return h.hexdigest()[:16]


def spec_from_dir(d: Path, dispersion: Dispersion, seed: int, **kw) -> StudySpec:
    summary = json.loads((d / "summary.json").read_text())
    files = {n: (d / n).read_text() for n in ("scenario.geojson", "summary.json", "paths.geojson")}
    for vid in summary["vehicles"]:
        files[f"{vid}.plan"] = (d / f"{vid}.plan").read_text()
    return StudySpec(files=files, dispersion=dispersion, seed=seed, **kw)


class Study:
    """A spec made ready to fly: the scenario, missions, tracks and one run's fleet (cached per process)."""

    def __init__(self, spec: StudySpec) -> None:
        import tempfile

        from .fly import load_tracks
        from .mavlink.files import read_mission_file
        from .scenario import load_scenario
        from .sim.flight import fleet_sim_for, in_scenario_wind
        from .sim.model import AutopilotParams
        from .sim.timing import px4_params
        from .wind import local_wind_vector

        self.spec = spec
        with tempfile.TemporaryDirectory() as tmp:
            t = Path(tmp)
            for n, text in spec.files.items():
                (t / n).write_text(text)
            self.sc = load_scenario(t / "scenario.geojson")
            self.summary = json.loads(spec.files["summary.json"])
            self.tracks = load_tracks(t, self.sc, self.summary)
            missions = {vid: read_mission_file(t / f"{vid}.plan")[1] for vid in self.summary["vehicles"]}
        if any(tr.from_runway for tr in self.tracks.values()):
            raise ValueError("assess studies missions that start at their release points; this plan starts "
                             "from runways (its take-offs and landings are not modelled here)")
        base = px4_params() if spec.autopilot == "px4" else AutopilotParams()
        self.params = in_scenario_wind(base, self.sc, force=True)
        self.sim0, self.vids, wps, _ = fleet_sim_for(self.sc, missions, self.params)
        self.V = len(self.vids)
        self.track_list = [self.tracks[v] for v in self.vids]
        self.w_plan = np.asarray(local_wind_vector(self.sc.mission.wind, self.sc.frame), float)
        d = spec.dispersion
        wmax = float(np.hypot(*self.w_plan)) + 4.0 * (d.wind_sigma_mps + d.gust_sigma_mps) * math.sqrt(2)
        self.tab = control.TrackTables(self.track_list, wmax / min(tr.vmin_tas for tr in self.track_list))
        self.required = np.array([tr.required_s for tr in self.track_list])
        self.tgt_xy = np.array([tr.target_xy for tr in self.track_list])
        ang = np.array([tr.target_angle for tr in self.track_list])
        self.app = np.column_stack([np.cos(ang), np.sin(ang)])
        air = self.sc.mission.atmosphere
        self.air = air
        self.alt = np.array([tr.alt_amsl_m for tr in self.track_list])
        self.lo_eas = np.array([air.tas_to_eas(tr.vmin_tas, tr.alt_amsl_m) for tr in self.track_list])
        self.hi_eas = np.array([air.tas_to_eas(tr.vmax_tas, tr.alt_amsl_m) for tr in self.track_list])
        self.tas_per_eas = np.array([air.eas_to_tas(1.0, a) for a in self.alt])
        self.lag = 5.0 if spec.autopilot == "px4" else 0.0  # fly.AIRSPEED_RESPONSE_S by autopilot
        self.lead_s = RELEASE_CLIP * d.release_sigma_s  # simulated time before the mission clock's zero
        self.lead_s = math.ceil(self.lead_s / self.params.dt_s) * self.params.dt_s
        self.t_end = self.lead_s + float(self.required.max()) + RELEASE_CLIP * d.release_sigma_s + 120.0
        self.n_noise = int(math.ceil(self.t_end / NOISE_DT_S)) + 1
        self.target_leg = []
        for w in wps:
            dd = np.hypot(*(w - w[-1]).T)
            self.target_leg.append(int(np.nonzero(dd < 1.0)[0][0]))
        self.target_leg = np.array(self.target_leg)

    def authority(self) -> tuple[np.ndarray, np.ndarray]:
        """Per vehicle, in the plan's wind: how many seconds late at its release the speed window's fastest end
        can still take out, and how many early its slowest end can (the whole path at one airspeed)."""
        k = np.arange(self.V)
        rem = self.tab.remaining(k, np.zeros(self.V), self.tab.release_xy, np.ones(self.V, bool))
        air = control.Air(self.tab, rem, np.tile(self.w_plan, (self.V, 1)))
        lo, hi = self.lo_eas * self.tas_per_eas, self.hi_eas * self.tas_per_eas
        return self.required - air.time(rem, hi), air.time(rem, lo) - self.required

    def draws(self, run: int) -> dict:
        """Run ``run``'s dispersion: always the same numbers, drawn in the same order."""
        d, V = self.spec.dispersion, self.V
        rng = np.random.default_rng([self.spec.seed, run])
        out = {"wind": rng.standard_normal(2) * d.wind_sigma_mps,
               "release": np.clip(rng.standard_normal(V), -RELEASE_CLIP, RELEASE_CLIP) * d.release_sigma_s,
               "bias": rng.standard_normal(V) * d.airspeed_bias_sigma,
               "gust": rng.standard_normal((self.n_noise, 2)),
               "track": rng.standard_normal((self.n_noise, V))}
        return out


def _gauss_markov(white: np.ndarray, sigma: float, tau: float) -> np.ndarray:
    """First-order Gauss-Markov series (stationary, std ``sigma``, one step NOISE_DT_S) from unit white noise,
    one series per row."""
    if sigma == 0:
        return np.zeros_like(white)
    from scipy.signal import lfilter

    a = math.exp(-NOISE_DT_S / tau)
    y0 = sigma * white[:, 0]
    rest = lfilter([sigma * math.sqrt(1.0 - a * a)], [1.0, -a], white[:, 1:], axis=1, zi=(a * y0)[:, None])[0]
    return np.concatenate([y0[:, None], rest], axis=1)


_CACHE: dict[str, Study] = {}


def study_of(spec: StudySpec) -> Study:
    k = spec.key()
    if k not in _CACHE:
        _CACHE.clear()
        _CACHE[k] = Study(spec)
    return _CACHE[k]


def run_chunk(spec: StudySpec, mode: str, runs: list[int], record: bool = False,
              given: dict[int, dict] | None = None) -> dict:
    """Fly runs ``runs`` in ``mode`` ("open_loop" / "with_fly"): per run the arrival errors (s, nan: never
    arrived) and the least 3D distance between two aircraft before they arrive; ``record``: also their
    tracks every RECORD_DT_S and the commands sent. ``given``: run -> {"wind": (2,) local m/s, "release":
    (V,) s} in place of those draws (a flight measured elsewhere, flown again here)."""
    st = study_of(spec)
    d, V, R = spec.dispersion, st.V, len(runs)
    n = V * R
    dr = [st.draws(r) | (given or {}).get(r, {}) for r in runs]
    lead = st.lead_s
    if given:
        dt0 = st.params.dt_s
        lead = max(lead, math.ceil(max(-float(np.min(x["release"])) for x in dr) / dt0) * dt0)
    t_end = st.t_end + (lead - st.lead_s) + max(0.0, max(float(np.max(x["release"])) for x in dr))
    sim = st.sim0.tiled(R)
    dt = st.params.dt_s
    release = np.concatenate([x["release"] for x in dr])
    sim.start_s = lead + release
    sim.speed_factor = 1.0 + np.concatenate([x["bias"] for x in dr])
    wind0 = st.w_plan + np.array([x["wind"] for x in dr])  # (R, 2)
    K = st.n_noise
    gust = _gauss_markov(np.concatenate([x["gust"].T for x in dr]), d.gust_sigma_mps, d.gust_tau_s).reshape(R, 2, K)
    track_err = _gauss_markov(np.concatenate([x["track"].T for x in dr]), d.tracking_sigma_mps,
                              d.tracking_tau_s).reshape(R, V, K)
    vi = np.tile(np.arange(V), R)  # each row's vehicle
    ri = np.repeat(np.arange(R), V)  # each row's run (in this chunk)
    required = lead + st.required[vi]
    tgt, app = st.tgt_xy[vi], st.app[vi]
    tleg = st.target_leg[vi]
    arrival = np.full(n, np.nan)
    prev_along = ((sim.pos - tgt) * app).sum(1)
    min_d = np.full(R, np.inf)
    pairs = [(a, b) for a in range(V) for b in range(a + 1, V)]
    closed = mode == "with_fly"
    tel_every = max(1, int(round(1.0 / (spec.telemetry_hz * dt))))
    lat = int(round(spec.latency_s / dt))
    rec_every = max(1, int(round(RECORD_DT_S / dt)))
    # the controller's state per row (fly.VehicleFollower's, in arrays)
    s = np.zeros(n)
    t_prev = np.full(n, np.nan)
    w_est = np.tile(st.w_plan, (n, 1))
    w_has = np.zeros(n, bool)
    w_t = np.full(n, np.nan)
    last_t = np.full(n, -np.inf)
    last_eas = np.full(n, np.nan)
    force = np.zeros(n, bool)
    short = np.zeros(n, bool)  # the last decision SHORT_CHECK_S or more before the arrival found the window short
    released = np.zeros(n, bool)
    done = np.zeros(n, bool)
    lo = st.lo_eas[vi] * st.tas_per_eas[vi]
    hi = st.hi_eas[vi] * st.tas_per_eas[vi]
    fixes: list = []  # (deliver step, fix) in flight on the downlink
    cmds: list = []  # (apply step, rows, eas) on the uplink
    sent: list = []
    tracks: list = []
    step = 0
    while sim.t < t_end:
        k = min(int(sim.t / NOISE_DT_S), st.n_noise - 1)
        sim.wind = wind0[ri] + gust[ri, :, k]
        sim.speed_offset = track_err[ri, vi, k]
        if closed and step % tel_every == 0:
            heading = np.column_stack([np.cos(sim.psi), np.sin(sim.psi)])
            fixes.append((step + lat, sim.t, sim.pos.copy(), sim.v[:, None] * heading + sim.wind, heading,
                          sim.v / sim.speed_factor, sim.airborne.copy()))
        while closed and fixes and fixes[0][0] <= step:
            _, t_fix, pos, vel, heading, tas_rep, air = fixes.pop(0)
            # wind from the velocity: ground velocity minus the reported airspeed along the heading
            est = vel - tas_rep[:, None] * heading
            smooth = control.smoothed_wind(w_est, est, t_fix - np.nan_to_num(w_t), WIND_TIME_CONSTANT_S)
            w_est = np.where(w_has[:, None], smooth, est)
            w_has[:], w_t[:] = True, t_fix
            newly = ~released & air & (t_fix >= sim.start_s)
            released |= newly
            force |= newly
            act = released & ~done
            if act.any():
                i = np.nonzero(act)[0]
                ahead = control.progress_ahead(t_fix - t_prev[i],
                                               control.max_ground_speed(st.tab.vmax_tas[vi[i]], w_est[i]))
                s[i], _ = st.tab.progress(vi[i], s[i], ahead, pos[i])
                t_prev[i] = t_fix
                along = ((pos[i] - tgt[i]) * app[i]).sum(1)
                fin = (s[i] >= st.tab.length[vi[i]] - ARRIVAL_PROGRESS_M) & (along >= 0)
                done[i[fin]] = True
                i = i[~fin]
                # only where the command rule could send now (the decision itself keeps no state): exact
                i = i[(t_fix - last_t[i]) >= COMMAND_INTERVAL_S]
                if len(i):
                    va, side, _, _ = control.decide(
                        st.tab, vi[i], t_fix - lead, s[i], pos[i], np.ones(len(i), bool), w_est[i], None,
                        required[i] - t_fix, lo[i], hi[i], tas_rep[i], np.full(len(i), st.lag))
                    early = (required[i] - t_fix) > SHORT_CHECK_S
                    short[i[early]] = side[early] != control.INSIDE
                    eas = va / st.tas_per_eas[vi[i]]
                    send, eas = control.command_rule(np.full(len(i), t_fix), eas, last_t[i], last_eas[i],
                                                     st.lo_eas[vi[i]], st.hi_eas[vi[i]], force[i],
                                                     COMMAND_INTERVAL_S, DEADBAND_MPS)
                    j = i[send]
                    if len(j):
                        last_t[j], last_eas[j], force[j] = t_fix, eas[send], False
                        cmds.append((step + lat, j, eas[send]))
                        if record:
                            sent.extend((int(ri[r]), int(vi[r]), round(t_fix - lead, 3), round(float(e), 3))
                                        for r, e in zip(j, eas[send]))
        while cmds and cmds[0][0] <= step:
            _, j, eas = cmds.pop(0)
            leg = sim.leg[j]
            cols = np.arange(sim.spd.shape[1])[None, :] >= np.maximum(leg - 1, 0)[:, None]
            sim.spd[j] = np.where(cols, eas[:, None], sim.spd[j])  # the rest of the mission flies it
        sim.step()
        step += 1
        rel = sim.pos - tgt
        along = (rel * app).sum(1)
        lateral = np.abs(rel[:, 0] * app[:, 1] - rel[:, 1] * app[:, 0])
        cross = np.isnan(arrival) & (prev_along < 0) & (along >= 0) & (sim.leg >= tleg) & (lateral < 1000.0)
        if cross.any():
            frac = -prev_along[cross] / (along[cross] - prev_along[cross])
            arrival[cross] = sim.t - dt + frac * dt
        prev_along = along
        if step % rec_every == 0 and V > 1:
            flying = np.isnan(arrival) & sim.airborne
            p = sim.pos.reshape(R, V, 2)
            z = sim.z.reshape(R, V)
            fl = flying.reshape(R, V)
            for a, b in pairs:
                dd = np.sqrt(((p[:, a] - p[:, b]) ** 2).sum(1) + (z[:, a] - z[:, b]) ** 2)
                min_d = np.minimum(min_d, np.where(fl[:, a] & fl[:, b], dd, np.inf))
            if record:
                tracks.append((round(sim.t - lead, 3), sim.pos.copy()))
        if not np.isnan(arrival).any() and sim.t > np.nanmax(arrival) + 5.0:
            break
    err = (arrival - required).reshape(R, V)
    out = {"runs": list(runs), "error_s": err, "min_distance_m": min_d, "window_short": short.reshape(R, V),
           "release_s": release.reshape(R, V), "wind_error_mps": wind0 - st.w_plan}
    if record:
        out["tracks"] = [(t, p.reshape(R, V, 2)) for t, p in tracks]
        out["commands"] = sent
    return out


# ---------------------------------------------------------------------------------------------- engines
def chunks_of(n_runs: int, chunk: int) -> list[list[int]]:
    return [list(range(a, min(a + chunk, n_runs))) for a in range(0, n_runs, chunk)]


def _merge(parts: list[dict], n_runs: int, V: int) -> dict:
    err = np.full((n_runs, V), np.nan)
    mind = np.full(n_runs, np.inf)
    rel = np.zeros((n_runs, V))
    wind = np.zeros((n_runs, 2))
    short = np.zeros((n_runs, V), bool)
    for p in parts:
        r = np.asarray(p["runs"])
        short[r] = p["window_short"]
        err[r], mind[r], rel[r], wind[r] = p["error_s"], p["min_distance_m"], p["release_s"], p["wind_error_mps"]
    return {"error_s": err, "min_distance_m": mind, "release_s": rel, "wind_error_mps": wind, "window_short": short}


def run_local(spec: StudySpec, tasks: list[tuple[str, list[int]]], workers: int, progress=None) -> tuple[list, dict]:
    """The tasks on this machine's cores: forked worker processes (``workers`` 1: in this process)."""
    done: list = []
    if workers <= 1:
        for mode, runs in tasks:
            done.append((mode, run_chunk(spec, mode, runs)))
            if progress:
                progress(len(done), len(tasks))
        return done, {"engine": "local", "workers": 1}
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as ex:
        futs = {ex.submit(run_chunk, spec, mode, runs): mode for mode, runs in tasks}
        for f in as_completed(futs):
            done.append((futs[f], f.result()))
            if progress:
                progress(len(done), len(tasks))
    return done, {"engine": "local", "workers": workers}


def run_dask(spec: StudySpec, tasks: list[tuple[str, list[int]]], address, progress=None) -> tuple[list, dict]:
    """The tasks on a Dask distributed cluster (``address``: its scheduler, or a distributed.Client). A task
    whose worker dies is run again by the scheduler on another; the workers lost and the tasks run again are
    reported."""
    try:
        from distributed import Client, as_completed
    except ImportError as e:
        raise RuntimeError("--scheduler needs dask's distributed package: pip install 'gcs-planner[assess]'") from e
    client = address if isinstance(address, Client) else Client(address, timeout=20)
    try:
        seen = set(client.scheduler_info()["workers"])
        if not seen:
            client.wait_for_workers(1, timeout=60)
            seen = set(client.scheduler_info()["workers"])
        sp = client.scatter(spec, broadcast=True)
        futs = [client.submit(run_chunk, sp, mode, runs, key=f"assess-{spec.key()}-{mode}-{runs[0]}", pure=False)
                for mode, runs in tasks]
        mode_of = {f.key: m for f, (m, _) in zip(futs, tasks)}
        done, lost = [], set()
        for f in as_completed(futs):
            done.append((mode_of[f.key], f.result()))
            now = set(client.scheduler_info()["workers"])
            lost |= seen - now
            seen |= now
            if progress:
                progress(len(done), len(tasks))
        keys = [f.key for f in futs]

        def suspicious(dask_scheduler, keys=keys):
            return sum(dask_scheduler.tasks[k].suspicious for k in keys if k in dask_scheduler.tasks)
        rerun = int(client.run_on_scheduler(suspicious))
        info = {"engine": "dask", "scheduler": client.scheduler.address, "workers": len(seen - lost),
                "workers_lost": sorted(lost), "tasks_run_again": rerun}
        del futs
        return done, info
    finally:
        if not isinstance(address, Client):
            client.close()


def study(spec: StudySpec, n_runs: int, modes=MODES, chunk: int = 50, workers: int = 1, scheduler=None,
          progress=None) -> dict:
    """The whole study: every mode's runs, chunked (the chunking never changes a run's result), on the local
    cores or a Dask cluster; returns assess.json's document."""
    st = study_of(spec)
    tasks = [(m, runs) for m in modes for runs in chunks_of(n_runs, chunk)]
    import time

    t0 = time.perf_counter()
    if scheduler is not None:
        done, info = run_dask(spec, tasks, scheduler, progress)
    else:
        done, info = run_local(spec, tasks, workers, progress)
    info["seconds"] = round(time.perf_counter() - t0, 2)
    info["chunk_runs"] = chunk
    merged = {m: _merge([p for mm, p in done if mm == m], n_runs, st.V) for m in modes}
    return summarize(st, merged, n_runs, info)


def _quantiles(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if not len(x):
        return {}
    q = np.percentile(x, [1, 5, 50, 95, 99])
    return {"mean": round(float(x.mean()), 4), "std": round(float(x.std()), 4),
            **{f"p{p}": round(float(v), 4) for p, v in zip((1, 5, 50, 95, 99), q)},
            "min": round(float(x.min()), 4), "max": round(float(x.max()), 4)}


def _histogram(x: np.ndarray, bins: int = 40) -> dict:
    x = x[np.isfinite(x)]
    if not len(x):
        return {"edges": [], "counts": []}
    lim = max(float(np.max(np.abs(x))), 0.5)
    counts, edges = np.histogram(x, bins=bins, range=(-lim, lim))
    return {"edges": [round(float(e), 4) for e in edges], "counts": [int(c) for c in counts]}


def summarize(st: Study, merged: dict, n_runs: int, info: dict) -> dict:
    spec = st.spec
    tol, dsafe = spec.tolerance_s, st.sc.mission.safety_distance_m
    order = np.argsort(st.required, kind="stable")
    doc = {"runs": n_runs, "seed": spec.seed, "tolerance_s": tol, "safety_distance_m": dsafe,
           "dispersion": dataclasses.asdict(spec.dispersion),
           "telemetry": {"rate_hz": spec.telemetry_hz, "latency_s": spec.latency_s}, "autopilot": spec.autopilot,
           "vehicles": list(st.vids),
           "planned_arrival_s": {v: round(float(x), 3) for v, x in zip(st.vids, st.required)},
           "engine": info, "modes": {}}
    for mode, m in merged.items():
        err, mind = m["error_s"], m["min_distance_m"]
        ok = np.abs(err) <= tol
        per = {}
        for i, vid in enumerate(st.vids):
            e = err[:, i]
            per[vid] = {"p_on_time": round(float(ok[:, i].mean()), 4), "never_arrived": int(np.isnan(e).sum()),
                        "error_s": _quantiles(e), "histogram": _histogram(e)}
        fleet = {"p_all_on_time": round(float(ok.all(1).mean()), 4),
                 "p_separation_below_safety": round(float((mind < dsafe).mean()), 4) if st.V > 1 else None,
                 "min_distance_m": _quantiles(mind) if st.V > 1 else None}
        if st.V > 1:
            gaps = np.diff(err[:, order], axis=1)  # arrival order of the plan: each gap's error
            fleet["spread_s"] = _quantiles(np.nanmax(err, 1) - np.nanmin(err, 1))
            fleet["gap_error_s"] = {f"{st.vids[order[k]]}->{st.vids[order[k + 1]]}": _quantiles(gaps[:, k])
                                    for k in range(st.V - 1)}
        worst_key = np.where(np.isnan(err), np.inf, np.abs(err)).max(1)
        worst = np.argsort(-worst_key, kind="stable")[:5]
        fleet["worst_runs"] = [{"run": int(r), "seed": [spec.seed, int(r)],
                                "error_s": {v: None if np.isnan(err[r, i]) else round(float(err[r, i]), 3)
                                            for i, v in enumerate(st.vids)},
                                "min_distance_m": None if not np.isfinite(mind[r]) else round(float(mind[r]), 1),
                                "release_s": {v: round(float(m["release_s"][r, i]), 3) for i, v in enumerate(st.vids)},
                                "wind_error_mps": [round(float(x), 3) for x in m["wind_error_mps"][r]]}
                               for r in worst]
        closest = int(np.argmin(mind)) if st.V > 1 else None
        fleet["closest_run"] = closest
        if mode == "with_fly":
            late, early = st.authority()
            rel = m["release_s"]
            for i, vid in enumerate(st.vids):
                sh = m["window_short"][:, i]
                per[vid]["p_window_short"] = round(float(sh.mean()), 4)
                per[vid]["p_on_time_where_window_enough"] = (round(float(ok[~sh, i].mean()), 4) if (~sh).any()
                                                             else None)
                per[vid]["authority_s"] = {"late": round(float(late[i]), 2), "early": round(float(early[i]), 2)}
                # releases alone beyond what the speed window can take out (wind errors come on top)
                per[vid]["p_release_beyond_authority"] = round(float(((rel[:, i] > late[i])
                                                                      | (-rel[:, i] > early[i])).mean()), 4)
        doc["modes"][mode] = {"vehicles": per, "fleet": fleet,
                              "runs": {"error_s": [[None if np.isnan(x) else round(float(x), 4) for x in row]
                                                   for row in err],
                                       "min_distance_m": [None if not np.isfinite(x) else round(float(x), 2)
                                                          for x in mind]}}
    return doc


def replay(spec: StudySpec, run: int, modes=MODES) -> dict:
    """Run ``run`` alone, with its tracks and commands: the same numbers as in the study."""
    st = study_of(spec)
    out = {"run": run, "seed": [spec.seed, run], "vehicles": list(st.vids), "modes": {}}
    for mode in modes:
        r = run_chunk(spec, mode, [run], record=True)
        out["modes"][mode] = {
            "error_s": {v: None if np.isnan(x) else round(float(x), 4) for v, x in zip(st.vids, r["error_s"][0])},
            "min_distance_m": (None if not np.isfinite(r["min_distance_m"][0])
                               else round(float(r["min_distance_m"][0]), 2)),
            "release_s": {v: round(float(x), 3) for v, x in zip(st.vids, r["release_s"][0])},
            "wind_error_mps": [round(float(x), 3) for x in r["wind_error_mps"][0]],
            "commands": [{"vehicle": st.vids[v], "t_s": t, "eas_mps": e} for _, v, t, e in r["commands"]],
            "tracks": {v: [[t, round(float(p[0, i, 0]), 1), round(float(p[0, i, 1]), 1)] for t, p in r["tracks"][::4]]
                       for i, v in enumerate(st.vids)}}
    return out
