"""`gcs-planner assess`: a dispersion study of a plan directory (how likely the plan holds), on this machine's
cores or a Dask cluster."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult, Outcome
from .links import write_atomic


def _sigma_tau(text: str | None, name: str, tau_default: float) -> tuple[float, float]:
    if text is None:
        return 0.0, tau_default
    parts = text.split(",")
    try:
        sigma = float(parts[0])
        tau = float(parts[1]) if len(parts) > 1 else tau_default
    except ValueError:
        raise UsageError(f"{name}: expected SIGMA or SIGMA,TAU (numbers), got {text!r}") from None
    if len(parts) > 2 or not (math.isfinite(sigma) and sigma >= 0 and math.isfinite(tau) and tau > 0):
        raise UsageError(f"{name}: expected SIGMA >= 0 or SIGMA,TAU with TAU > 0, got {text!r}")
    return sigma, tau


def dispersion_of(args):
    from ..assess import Dispersion

    gust, gust_tau = _sigma_tau(args.gust, "--gust", 20.0)
    trk, trk_tau = _sigma_tau(args.tracking_error, "--tracking-error", 10.0)
    d = Dispersion(wind_sigma_mps=args.wind_error, gust_sigma_mps=gust, gust_tau_s=gust_tau,
                   release_sigma_s=args.release_error, airspeed_bias_sigma=args.airspeed_bias,
                   tracking_sigma_mps=trk, tracking_tau_s=trk_tau)
    try:
        d.check()
    except ValueError as e:
        raise UsageError(str(e)) from None
    return d


class _Bar:
    def __init__(self, out) -> None:
        self.out = out
        self.t0 = time.monotonic()

    def __call__(self, done: int, total: int) -> None:
        el = time.monotonic() - self.t0
        eta = el / done * (total - done) if done else math.nan
        n = int(30 * done / total)
        self.out.progress(f"[{'#' * n}{'.' * (30 - n)}] {done}/{total} chunks, {el:.0f} s, ETA {eta:.0f} s")


def cmd_assess(args, out) -> CommandResult:
    from .. import assess

    d = Path(args.dir)
    for need in ("summary.json", "paths.geojson", "scenario.geojson"):
        if not (d / need).exists():
            raise UsageError(f"{d}: no {need} (assess reads a directory written by `gcs-planner plan`)")
    if args.runs < 1:
        raise UsageError(f"--runs must be >= 1 (got {args.runs})")
    if args.chunk < 1:
        raise UsageError(f"--chunk must be >= 1 (got {args.chunk})")
    if not (args.telemetry_hz > 0 and args.latency >= 0 and args.tolerance > 0):
        raise UsageError("--telemetry-hz and --tolerance must be > 0 and --latency >= 0")
    modes = ("open_loop",) if args.open_loop else ("with_fly",) if args.with_fly else assess.MODES
    try:
        spec = assess.spec_from_dir(d, dispersion_of(args), args.seed, telemetry_hz=args.telemetry_hz,
                                    latency_s=args.latency, tolerance_s=args.tolerance, autopilot=args.autopilot)
    except (OSError, KeyError, json.JSONDecodeError) as e:
        raise UsageError(f"{d}: not a complete plan directory ({type(e).__name__}: {e})") from None
    try:
        assess.study_of(spec)
    except ValueError as e:
        raise UsageError(f"{d}: {e}") from None
    if args.replay is not None:
        if not 0 <= args.replay < args.runs:
            raise UsageError(f"--replay K: K must be a run of the study, 0..{args.runs - 1} (got {args.replay})")
        doc = assess.replay(spec, args.replay, modes)
        path = d / f"assess-run-{args.replay}.json"
        write_atomic(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")
        out.emit_json({k: v for k, v in doc.items() if k != "modes"} | {
            "modes": {m: {k: v for k, v in r.items() if k != "tracks"} for m, r in doc["modes"].items()}})
        for m, r in doc["modes"].items():
            errs = ", ".join(f"{v} {e:+.3f}" if e is not None else f"{v} never" for v, e in r["error_s"].items())
            out.text(f"run {args.replay} {m}: {errs} s; closest {r['min_distance_m']} m")
        out.text(f"wrote {path}")
        return CommandResult.of(True, Outcome.OK)
    workers = args.workers or os.cpu_count() or 1
    doc = assess.study(spec, args.runs, modes, chunk=args.chunk, workers=workers, scheduler=args.scheduler,
                       progress=_Bar(out))
    doc["command"] = " ".join(["gcs-planner", "assess"] + sys.argv[2:]) if sys.argv[1:2] == ["assess"] else None
    text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    write_atomic(d / "assess.json", text)
    if not args.no_page:
        from ..assess_page import write_page

        worst = doc["modes"][modes[-1]]["fleet"]["worst_runs"][0]["run"]
        write_page(d, doc, assess.replay(spec, worst, modes))
    out.emit_json({k: v for k, v in doc.items() if k != "modes"} | {
        "modes": {m: {k: v for k, v in r.items() if k != "runs"} for m, r in doc["modes"].items()}})
    eng = doc["engine"]
    out.text(f"{args.runs} runs x {len(modes)} modes in {eng['seconds']:.1f} s ({eng['engine']}, {eng['workers']} "
             f"workers); tolerance {args.tolerance:g} s, safety distance {doc['safety_distance_m']:g} m")
    if eng.get("workers_lost"):
        out.warn(f"{len(eng['workers_lost'])} worker(s) lost during the study; the scheduler ran "
                 f"{eng['tasks_run_again']} task(s) again elsewhere: no run was lost")
    for m, r in doc["modes"].items():
        f = r["fleet"]
        sep = ("" if f["p_separation_below_safety"] is None
               else f", P(closer than the safety distance) {f['p_separation_below_safety']:.3f}")
        out.text(f"{m}: P(all on time) {f['p_all_on_time']:.3f}{sep}")
        for vid, v in r["vehicles"].items():
            q = v["error_s"]
            why = ("" if "authority_s" not in v else
                   f"; the window takes out {v['authority_s']['late']:.1f} s late / {v['authority_s']['early']:.1f} s "
                   f"early; short of it in {100 * v['p_window_short']:.1f} % of runs, on time in "
                   f"{100 * (v['p_on_time_where_window_enough'] or 0):.1f} % of the others")
            out.text(f"  {vid}: P(on time) {v['p_on_time']:.3f}, error p5 {q.get('p5', math.nan):+.2f} "
                     f"median {q.get('p50', math.nan):+.2f} p95 {q.get('p95', math.nan):+.2f} s{why}")
        w = f["worst_runs"][0]
        out.text(f"  worst run {w['run']} (replay: --replay {w['run']})")
    out.text(f"wrote {d / 'assess.json'}" + ("" if args.no_page else f" and {d / 'assess.html'}"))
    return CommandResult.of(True, Outcome.OK)


def register(add) -> None:
    sp = add("assess", "dispersion study of the missions in DIR: N simulated flights with wind, release and "
                       "airspeed errors, flown open loop and with fly's controller; the probability of arriving "
                       "on time and of losing separation (DIR/assess.json, DIR/assess.html)", cmd_assess)
    sp.add_argument("dir", metavar="DIR", help="a directory written by plan (missions released in the air)")
    sp.add_argument("--runs", type=int, default=1000, metavar="N", help="flights per mode (default 1000)")
    sp.add_argument("--seed", type=int, default=0, metavar="S",
                    help="study seed: run K draws its errors from numpy's default_rng([S, K]) (default 0)")
    g = sp.add_argument_group("dispersions (each Gaussian, independent; 0: none)")
    g.add_argument("--wind-error", type=float, default=0.0, metavar="SIGMA",
                   help="constant error of the forecast wind, m/s per component (east, north)")
    g.add_argument("--gust", metavar="SIGMA[,TAU]",
                   help="gusts: a first-order Gauss-Markov wind per component, m/s, time constant TAU s (default 20)")
    g.add_argument("--release-error", type=float, default=0.0, metavar="SIGMA",
                   help="each aircraft's release time error, s (late > 0), clipped at 5 sigma")
    g.add_argument("--airspeed-bias", type=float, default=0.0, metavar="FRACTION",
                   help="each aircraft's airspeed sensor bias: it truly flies (1 + FRACTION x N(0,1)) x what it "
                        "reports")
    g.add_argument("--tracking-error", metavar="SIGMA[,TAU]",
                   help="the autopilot's airspeed wandering around the command: Gauss-Markov, m/s, TAU s (default 10)")
    m = sp.add_mutually_exclusive_group()
    m.add_argument("--with-fly", action="store_true", help="only with fly's controller")
    m.add_argument("--open-loop", action="store_true", help="only open loop (the mission's own speeds)")
    sp.add_argument("--tolerance", type=float, default=0.5, metavar="S", help="on time: |error| <= S (default 0.5)")
    sp.add_argument("--telemetry-hz", type=float, default=10.0, metavar="HZ",
                    help="the position rate fly's controller sees (default 10)")
    sp.add_argument("--latency", type=float, default=0.1, metavar="S",
                    help="telemetry and command latency, each way (default 0.1 s)")
    sp.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot",
                    help="whose path following to model (as simulate; px4: fly allows for its 5 s airspeed lag)")
    e = sp.add_argument_group("engine")
    e.add_argument("--workers", type=int, default=None, metavar="N", help="local worker processes (default: all cores)")
    e.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on a Dask distributed cluster (pip install 'gcs-planner[assess]'); same results")
    e.add_argument("--chunk", type=int, default=250, metavar="RUNS",
                   help="runs per task (default 250); it never changes a run's result")
    sp.add_argument("--replay", type=int, default=None, metavar="K",
                    help="fly run K alone and write DIR/assess-run-K.json (its tracks and commands)")
    sp.add_argument("--no-page", action="store_true", help="do not write assess.html")
