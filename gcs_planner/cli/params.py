"""`gcs-planner params`: every vehicle's parameters into files of the usual formats."""

from __future__ import annotations

import json
import shutil
import tempfile
import threading
import time
from pathlib import Path

from ..errors import LinkError, UsageError
from ..outcome import CommandResult, Crash, Outcome
from .links import add_transport_options, links_of, sysids_of

AIR_FILE = "air.json"
AIR_ABOUT = ("each vehicle's barometer when its parameters were read (SCALED_PRESSURE: static pressure in hPa, the "
             "sensor's temperature in °C) and where (GLOBAL_POSITION_INT): `plan --air` takes the air of the day from "
             "it")
SUFFIX = {"mavproxy": ".parm", "mission-planner": ".param", "qgroundcontrol": ".params"}


def cmd_params(args, out) -> CommandResult:
    from ..mavlink.link import Link, autopilot_family, read_air, read_all_params, read_signing_key
    from ..params import write_params

    links = links_of(args)
    if not links:
        raise UsageError("give at least one --link VEHICLE=URL")
    dest = Path(args.out)
    if dest.exists() and not dest.is_dir():
        raise UsageError(f"--out {dest} exists and is not a directory")
    key = read_signing_key(args.signing_key) if args.signing_key else None
    sysids = sysids_of(args)
    results: dict[str, dict] = {}
    crashes: list[Crash] = []
    airs: dict[str, dict] = {}
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.tmp-", dir=dest.parent))

    def fetch(vid: str, url: str) -> None:
        try:
            link = Link(url, key)
        except LinkError as e:
            results[vid] = {"ok": False, "error": str(e)}
            return
        try:
            hb = link.heartbeat(args.heartbeat_timeout, sysids.get(vid))
            fam = autopilot_family(hb)
            values = read_all_params(link, hb.get_srcSystem(), hb.get_srcComponent(), bytewise=fam == "px4",
                                     timeout_s=args.timeout,
                                     progress=lambda k, n: out.progress(f"{vid}: parameter {k}/{n}"))
            path = tmp / f"{vid}{SUFFIX[args.format]}"
            write_params(path, {n: v for n, (v, _) in values.items()}, args.format, vehicle_id=hb.get_srcSystem(),
                         component_id=hb.get_srcComponent(), types={n: t for n, (_, t) in values.items()},
                         header=f"{vid}: system {hb.get_srcSystem()} ({fam}), read by gcs-planner params")
            air = read_air(link, hb.get_srcSystem(), hb.get_srcComponent())
            airs[vid] = {**air, "read_unix": round(time.time(), 3)}
            results[vid] = {"ok": True, "parameters": len(values), "file": str(dest / path.name),
                            "sysid": hb.get_srcSystem(), "autopilot": fam, "air": air}
        except LinkError as e:
            results[vid] = {"ok": False, "error": str(e)}
        except Exception as e:  # noqa: BLE001 - a crashed worker is an internal error, never silence
            crashes.append(Crash.of(f"params {vid}", e))
            results[vid] = {"ok": False, "error": f"internal error: {e}"}
        finally:
            link.close()

    try:
        threads = [threading.Thread(target=fetch, args=(v, u), daemon=True) for v, u in links.items()]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        ok = all(r["ok"] for r in results.values())
        if ok:  # all or nothing: a fleet's files are one set
            (tmp / AIR_FILE).write_text(json.dumps({"about": AIR_ABOUT, "vehicles": {v: airs[v] for v in links}},
                                                 indent=1) + "\n")
            dest.mkdir(exist_ok=True)
            for f in tmp.iterdir():
                f.replace(dest / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    results = {v: results[v] for v in links}
    out.emit_json({"vehicles": results, "ok": ok, "out": str(dest)})
    for vid, r in results.items():
        if not r["ok"]:
            out.text(f"{vid}: FAILED {r['error']}")
            continue
        a = r["air"]
        baro = ("no barometer reading" if a["press_abs_hpa"] is None
                else f"barometer {a['press_abs_hpa']:.2f} hPa, {a['temperature_c']:.1f} °C")
        out.text(f"{vid}: {r['parameters']} parameters -> {r['file']}; {baro}")
    if not ok:
        out.warn(f"nothing written into {dest}: every vehicle's parameters or none")
    return CommandResult.of(ok, Outcome.LINK, crashes)


def register(add) -> None:
    sp = add("params", "read every vehicle's parameters (PARAM_REQUEST_LIST, missing ones asked for again until all "
                       "are in) into files of a ground station's format, one per vehicle", cmd_params)
    add_transport_options(sp, fleet=True, protocol=False)
    sp.add_argument("--out", required=True, metavar="DIR",
                    help="directory for the files (VEHICLE.parm etc., and air.json: each vehicle's barometer reading, "
                         "for plan --air)")
    sp.add_argument("--format", choices=list(SUFFIX), default="mavproxy",
                    help="mavproxy (NAME VALUE, .parm; default), mission-planner (NAME,VALUE, .param) or "
                         "qgroundcontrol (tab-separated with vehicle and component ids, .params)")
    sp.add_argument("--timeout", type=float, default=90.0, metavar="S",
                    help="give up on a vehicle whose parameters are not all in after this long (default 90 s)")
