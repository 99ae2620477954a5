"""Upload through MAVSDK's MissionRaw plugin (``--backend mavsdk``), with the same read-back rule."""

from __future__ import annotations

import time

from ..errors import LinkError
from ..items import MissionItem
from .encode import ARDUPILOT, GENERIC, PX4, xy_from_int, xy_to_int
from .link import Stage, VehicleResult, home_item, verify_readback


def mavsdk_url(url: str) -> str:
    """pymavlink connection string -> MAVSDK connection URL."""
    if "?local_port=" in url:
        raise LinkError(f"{url}: ?local_port= is supported by the pymavlink backend only")
    if "://" in url:
        return url
    kind, _, rest = url.partition(":")
    if kind in ("udpout", "udpin", "tcpin"):
        return f"{kind}://{rest}"
    if kind == "udp":
        return f"udpin://{rest}"
    if kind == "tcp":
        return f"tcpout://{rest}"
    if url.startswith("/dev/") or url.upper().startswith("COM"):
        dev, _, baud = url.partition(",")
        return f"serial://{dev}:{baud or 57600}"
    raise LinkError(f"{url}: cannot turn this connection string into a MAVSDK URL")


def _to_mavsdk(items: list[MissionItem]):
    from mavsdk.plugins.mission_raw import MissionItem as MItem

    out = []
    for k, it in enumerate(items):
        x, y = xy_to_int(it.frame, it.x, it.y)  # rounded, never truncated
        out.append(MItem(seq=k, frame=it.frame, command=it.command, current=1 if k == 0 else 0,
                         autocontinue=int(it.autocontinue), param1=it.param1, param2=it.param2, param3=it.param3,
                         param4=it.param4, x=x, y=y, z=it.z, mission_type=0))
    return out


def from_mavsdk_item(m) -> MissionItem:
    """A MAVSDK MissionRaw(Server) MissionItem as the project's item (1e-7 degree integers to degrees)."""
    x, y = xy_from_int(m.frame, m.x, m.y)
    return MissionItem(command=m.command, frame=m.frame, param1=m.param1, param2=m.param2, param3=m.param3,
                       param4=m.param4, x=x, y=y, z=m.z, autocontinue=bool(m.autocontinue))


def upload_mavsdk(vid: str, url: str, items: list[MissionItem], timeout_s: float = 10.0,
                  home: tuple[float, float, float] | None = None) -> VehicleResult:
    """Upload with MAVSDK's MissionRaw, download again and compare as the autopilot stores items.

    MissionRaw passes items through as they are: for ArduPilot the home item goes first (seq 0) and
    the read-back skips it, as in the pymavlink client.
    """
    from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw, MissionRawError

    res = VehicleResult(vid, url)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        result = sdk.add_any_connection(mavsdk_url(url))
        if int(result) != 0:
            raise LinkError(f"{url}: MAVSDK could not open the connection ({result})")
        system = sdk.first_autopilot(timeout_s)
        if system is None:
            raise LinkError(f"{url}: no autopilot seen by MAVSDK within {timeout_s:g} s")
        mr = MissionRaw(system)
        family = {Autopilot.ARDUPILOT: ARDUPILOT, Autopilot.PX4: PX4}.get(system.autopilot_type(), GENERIC)
        res.extra["autopilot"] = family
        sent = ([home_item(home or (items[1].x, items[1].y, 0.0))] if family == ARDUPILOT else []) + list(items)
        res.items = len(sent)
        t0 = time.monotonic()
        res.stage = Stage.UPLOAD
        mr.upload_mission(_to_mavsdk(sent))
        res.upload_s = time.monotonic() - t0
        res.stage = Stage.READ_BACK
        t1 = time.monotonic()
        got = [from_mavsdk_item(m) for m in mr.download_mission()]
        res.readback_s = time.monotonic() - t1
        verify_readback(sent, got, family)
        res.ok = True
        res.stage = Stage.VERIFIED
    except MissionRawError as e:
        res.error = f"MAVSDK: {e}"
    except LinkError as e:
        res.error = str(e)
    finally:
        sdk.destroy()
    return res
