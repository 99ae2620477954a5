"""`gcs-planner upload`: upload a fleet's missions concurrently, each read back and compared."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult, Crash, Outcome
from .common import column_width
from .links import (
    TransferProgress,
    add_transport_options,
    fleet_jobs,
    geofence_of,
    links_of,
    sysids_of,
)


def cmd_upload(args, out) -> CommandResult:
    from ..mavlink.link import fleet_upload, read_signing_key
    from ..mavlink.protocol import ProtocolConfig

    d = Path(args.dir)
    links = links_of(args)
    if not links:
        raise UsageError("give at least one --link VEHICLE=URL")
    jobs = fleet_jobs(d, links, out, args.allow_changed)
    key = read_signing_key(args.signing_key) if args.signing_key else None
    from ..mavlink.shared import LinkPool

    pool = LinkPool(links, sysids_of(args), key, dialect="common")
    if args.backend == "mavsdk":
        if key is not None:
            raise UsageError("--signing-key is supported by the pymavlink backend only")
        if pool.shared_urls:
            raise UsageError("--backend mavsdk takes one URL per vehicle; vehicles sharing a link: use the "
                             "pymavlink backend (the default)")
        import threading

        from ..mavlink.mavsdk_backend import upload_mavsdk

        results: dict = {}
        def run(j):
            try:
                results[j[0]] = upload_mavsdk(j[0], j[1], j[2], args.heartbeat_timeout, j[3])
            except Exception as e:  # noqa: BLE001 - a crashed worker is a failed vehicle, never a silent success
                from ..mavlink.link import VehicleResult

                crash = Crash.of(f"upload {j[0]}", e)
                results[j[0]] = VehicleResult(j[0], j[1], error=f"internal error: {crash.summary}", crash=crash)

        ths = [threading.Thread(target=run, args=(j,)) for j in jobs]
        for t in ths:
            t.start()
        for t in ths:
            t.join()
        res = [results[j[0]] for j in jobs]
    else:
        cfg = ProtocolConfig(ack_timeout_s=args.ack_timeout, item_timeout_s=args.item_timeout, retries=args.retries)
        if not args.no_fence:
            jobs = [(*j, geofence_of(d, j[0])) for j in jobs]
        try:
            res = fleet_upload(jobs, cfg, sysids_of(args), key, args.heartbeat_timeout, args.attempts,
                               progress=TransferProgress(out), ready_s=args.ready_timeout, open_link=pool.open,
                               param_check=_param_check(args, d, out, {j[0]: j[2] for j in jobs}))
        finally:
            pool.close()
    doc = {"backend": args.backend, "vehicles": [r.as_dict() for r in res], "ok": all(r.ok for r in res)}
    out.emit_json(doc)
    w = column_width(r.vehicle_id for r in res)
    out.text(f"{'vehicle':<{w}} {'sysid':>5} {'items':>5} {'upload s':>9} {'read-back s':>11} {'retries':>7}  result")
    for r in res:
        extra = "".join(f", {k} {r.extra[k]}" for k in ("fence", "rally") if k in r.extra)
        out.text(f"{r.vehicle_id:<{w}} {r.sysid if r.sysid is not None else '-':>5} {r.items:>5} {r.upload_s:>9.2f} "
                 f"{r.readback_s:>11.2f} {r.retries:>7}  {'verified' if r.ok else 'FAILED at ' + r.stage}{extra}")
    for r in res:
        if not r.ok:
            print(f"FAIL {r.vehicle_id} ({r.url}): {r.error}", file=sys.stderr)
    return CommandResult.of(doc["ok"], Outcome.LINK, [r.crash for r in res])


def _param_check(args, d: Path, out, items: dict):
    """The check of the parameters `plan --params` made the timing for (None when the plan used none)."""
    import json

    try:
        summary = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    planned = {v: r["parameters"] for v, r in ((summary.get("autopilot_parameters") or {}).get("vehicles") or
                                              {}).items()}
    if not planned:
        return None
    from ..param_check import arrival_change_s, check_vehicle
    from ..scenario import load_scenario

    sc = load_scenario(d / "scenario.geojson")

    def check(vid: str, read) -> str | None:
        if vid not in planned:
            return None
        bad = check_vehicle(read, planned[vid])
        if not bad:
            return None
        unread = [n for n, (_, got) in bad.items() if got is None]
        changed = {n: got for n, (_, got) in bad.items() if got is not None}
        dt = arrival_change_s(sc, summary, vid, items[vid], changed) if changed else None
        text = "; ".join(f"{n} is {got:g} on the vehicle, the plan was made for {want:g}" if got is not None
                         else f"{n} could not be read (planned {want:g})" for n, (want, got) in bad.items())
        if dt is not None:
            text += f": by the timing model it arrives {abs(dt):.2f} s {'late' if dt > 0 else 'early'}"
        if args.allow_param_change and not unread:
            out.warn(f"{vid}: {text} (--allow-param-change: uploaded anyway)")
            return None
        return text + " (re-plan with `plan --params` from `gcs-planner params`, or give --allow-param-change)"
    return check


def register(add) -> None:
    sp = add("upload", "upload every vehicle's mission in DIR over its MAVLink link concurrently, read each back "
                       "and compare item for item; exit 0 only if all are verified, else 4", cmd_upload)
    sp.add_argument("dir", metavar="DIR")
    add_transport_options(sp, fleet=True)
    sp.add_argument("--backend", choices=["pymavlink", "mavsdk"], default="pymavlink",
                    help="mission protocol implementation (default: the project's pymavlink client)")
    sp.add_argument("--attempts", type=int, default=3,
                    help="whole-transfer attempts per vehicle when a transfer breaks off or reads back wrong; a "
                         "refusal with a result code is not retried (default 3)")
    sp.add_argument("--no-fence", action="store_true",
                    help="upload the mission only: not the geofence and rally points of each .plan (by default "
                         "they follow the mission to ArduPilot and PX4 autopilots, each read back and compared)")
    sp.add_argument("--allow-changed", action="store_true",
                    help="upload mission files edited since `plan` wrote them (manifest.json's SHA-256 differs); "
                         "without it such files are refused, since nothing verified them")
    sp.add_argument("--allow-param-change", action="store_true",
                    help="upload although a vehicle's parameters that the plan's timing was made for (`plan "
                         "--params`) differ (warned about, with the arrival error by the timing model); without it "
                         "such a vehicle is refused (exit 4)")
