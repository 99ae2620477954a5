"""Real links (pymavlink connections), heartbeats, signing, and the fleet upload / start logic."""

from __future__ import annotations

import re
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from ..errors import KeyFileError, LinkError, UsageError
from ..items import MissionItem
from ..outcome import Crash
from .encode import ARDUPILOT, GENERIC, PX4, compare_readback
from .protocol import MissionClient, MissionTransferError, ProtocolConfig, ReadbackMismatch

GCS_SYSID = 255
GCS_COMPID = 190
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
ARDUPLANE_MODE_AUTO = 10
NOT_READY_STATES = {1: "MAV_STATE_BOOT", 2: "MAV_STATE_CALIBRATING"}  # HEARTBEAT.system_status while starting
DEFAULT_READY_TIMEOUT_S = 30.0
MAV_MISSION_NO_SPACE = 4
# the vehicle gave up on this transfer, not on the mission (ArduPilot sends it when no item reached it for 8 s,
# e.g. through a lossy radio): a new attempt starts the transfer again
STILL_STARTING_RETRY_S = 0.5
DEFAULT_ATTEMPTS = 3  # whole transfers per vehicle (measured need: docs/mavlink.md "Defaults, measured")


def autopilot_family(hb) -> str:
    """'ardupilot', 'px4' or 'generic' from a HEARTBEAT's autopilot field."""
    return {MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT, MAV_AUTOPILOT_PX4: PX4}.get(int(hb.autopilot), GENERIC)


def read_signing_key(path: str | Path) -> bytes:
    """A 32-byte MAVLink 2 signing key from a file: 64 hex digits, or 32 raw bytes."""
    data = Path(path).read_bytes()
    text = data.strip()
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        pass
    if len(data) == 32:
        return data
    raise KeyFileError(f"{path}: a signing key must be 32 bytes (64 hex digits or 32 raw bytes), got {len(data)} "
                       "bytes")


LOCAL_PORT_RE = re.compile(r"^(udpout:[^?]+)\?local_port=(\d{1,5})$")


def split_local_port(url: str) -> tuple[str, int | None]:
    """``udpout:HOST:PORT?local_port=N`` -> ("udpout:HOST:PORT", N); any other URL unchanged."""
    m = LOCAL_PORT_RE.match(url)
    if m is None:
        if "?local_port=" in url:
            raise UsageError(f"{url}: ?local_port=N is for udpout:HOST:PORT links, with N in 1..65535")
        return url, None
    n = int(m.group(2))
    if not 0 < n < 65536:
        raise UsageError(f"{url}: local_port must be in 1..65535")
    return m.group(1), n


def force_mavlink2(conn) -> None:
    """Put a pymavlink connection on MAVLink 2 now. One opened as MAVLink 1 (no MAVLINK20 in the
    environment: a fresh process) replaces its parser by a new MAVLink 2 one at the first MAVLink 2
    byte it receives, and that new parser has no signing set up: a signed link would then accept
    unsigned messages and stop signing its own. Switching before ``setup_signing`` keeps it. The
    project's vehicle endpoint does this; client links are left as pymavlink opens them."""
    if not conn.mavlink20():
        conn.auto_mavlink_version(b"\xfd")


def vehicle_heartbeat(link, timeout_s: float, sysid: int | None = None, seen: dict | None = None) -> object:
    """Wait on ``link`` (a Link or a shared link's view) for a vehicle heartbeat (not a GCS's), of system
    ``sysid`` when given, sending our own GCS heartbeat meanwhile (so that udpin peers and proxies learn
    our address). ``seen``: the system ids heard on a shared connection, named when none answers."""
    end = time.monotonic() + timeout_s
    hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    next_hb = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_hb:
            link.send(hb)
            next_hb = time.monotonic() + 0.25
        m = link._recv_heartbeat(0.2)
        if m is None or m.type == mavlink2.MAV_TYPE_GCS:
            continue
        if sysid is not None and m.get_srcSystem() != sysid:
            continue
        return m
    sig = link.conn.mav.signing
    if sig.secret_key is not None and sig.badsig_count:
        raise LinkError(f"{link.url}: {sig.badsig_count} messages with a bad signature and no valid heartbeat "
                        f"within {timeout_s:g} s: wrong --signing-key?")
    if seen:
        heard = ", ".join(str(k) for k in sorted(seen) if k != GCS_SYSID)
        raise LinkError(f"{link.url}: no heartbeat of system {sysid} within {timeout_s:g} s (heard on this link: "
                        f"{heard or 'no vehicle'}; check --sysid)")
    raise LinkError(f"{link.url}: no vehicle heartbeat within {timeout_s:g} s")


class WaitsReady:
    """What a Link and a shared link's view (shared.LinkView) share on top of their ``heartbeat``."""

    def wait_ready(self, hb, timeout_s: float, sysid: int | None = None, progress=None) -> object:
        """Heartbeats until the vehicle has finished booting (system_status not BOOT/CALIBRATING).

        ArduPlane answers a mission upload while it is still starting with MAV_MISSION_NO_SPACE
        ("Only 0 items are supported"); its heartbeat says MAV_STATE_CALIBRATING until it is ready.
        """
        end = time.monotonic() + timeout_s
        while int(hb.system_status) in NOT_READY_STATES:
            if progress:
                progress(f"vehicle {hb.get_srcSystem()} is still starting ({NOT_READY_STATES[int(hb.system_status)]})")
            left = end - time.monotonic()
            if left <= 0:
                raise LinkError(f"{self.url}: vehicle {hb.get_srcSystem()} is still starting "
                                f"({NOT_READY_STATES[int(hb.system_status)]}) after {timeout_s:g} s")
            hb = self.heartbeat(min(left, 5.0), hb.get_srcSystem() if sysid is None else sysid)
        return hb


class Link(WaitsReady):
    """One pymavlink connection with a receive function suitable for MissionClient."""

    def __init__(self, url: str, signing_key: bytes | None = None, source_system: int = GCS_SYSID,
                 dialect: str = "common") -> None:
        self.url = url
        base, local_port = split_local_port(url)
        try:
            self.conn = mavutil.mavlink_connection(base, source_system=source_system, source_component=GCS_COMPID,
                                                   dialect=dialect, autoreconnect=False, force_connected=False)
        except Exception as e:  # noqa: BLE001 - pymavlink raises many kinds
            raise LinkError(f"{url}: cannot open link: {e}") from None
        if local_port is not None:
            # send from a fixed port: PX4 answers only the first address that talked to it, so every command
            # (upload, start, fly) must come from the same one
            try:
                self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.conn.port.bind(("0.0.0.0", local_port))
            except OSError as e:
                self.conn.close()
                raise LinkError(f"{url}: cannot send from local port {local_port}: {e}") from None
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.lock = threading.Lock()

    def send(self, msg) -> None:
        with self.lock:
            self.conn.mav.send(msg)

    def recv(self, timeout: float) -> object | None:
        return self.conn.recv_match(blocking=True, timeout=max(timeout, 0.001))

    def poll(self) -> object | None:
        """A message already received, or None at once."""
        return self.conn.recv_match(blocking=False)

    def heartbeat(self, timeout_s: float, sysid: int | None = None) -> object:
        """Wait for a vehicle heartbeat (not a GCS's); returns the message."""
        return vehicle_heartbeat(self, timeout_s, sysid)

    def _recv_heartbeat(self, timeout: float) -> object | None:
        return self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout)

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass


class Stage(StrEnum):
    """How far a vehicle's upload got (``VehicleResult.stage``): where it failed, or verified."""

    CONNECT = "connect"
    PREFLIGHT = "preflight"
    PARAMETERS = "parameters"  # the parameters the plan's timing was made for differ on the vehicle
    UPLOAD = "upload"
    READ_BACK = "read-back"
    FENCE = "fence"  # the geofence's upload and read-back (after the mission's)
    RALLY = "rally"  # the rally points' upload and read-back
    VERIFIED = "verified"


@dataclass
class VehicleResult:
    vehicle_id: str
    url: str
    ok: bool = False
    stage: Stage = Stage.CONNECT
    error: str = ""
    sysid: int | None = None
    items: int = 0
    upload_s: float = 0.0
    readback_s: float = 0.0
    retries: int = 0
    resent: int = 0
    extra: dict = field(default_factory=dict)
    crash: Crash | None = None  # the worker crashed (a bug): its traceback; the command exits 1

    def as_dict(self) -> dict:
        return {"vehicle": self.vehicle_id, "url": self.url, "verified": self.ok, "stage": self.stage,
                "error": self.error, "sysid": self.sysid, "items": self.items, "upload_s": round(self.upload_s, 3),
                "readback_s": round(self.readback_s, 3), "retries": self.retries, "resent_items": self.resent,
                **self.extra}


def home_item(home: tuple[float, float, float]) -> MissionItem:
    return MissionItem(command=16, frame=0, x=home[0], y=home[1], z=home[2])


def verify_readback(sent: list[MissionItem], got: list[MissionItem], family: str) -> None:
    """Raise ReadbackMismatch unless the vehicle holds exactly the items sent, compared as ``family``'s
    autopilot stores them; ArduPilot's seq 0 is its own home, not compared. Both backends use this."""
    skip = 1 if family == ARDUPILOT else 0
    diff = compare_readback(sent[skip:], got[skip:], family)
    if diff:
        raise ReadbackMismatch("read-back differs: " + "; ".join(diff[:3]))


def onboard_mission_problem(link: Link, ts: int, tc: int, family: str, expected: list[MissionItem],
                            cfg: ProtocolConfig | None = None) -> str | None:
    """Whether the vehicle holds the plan's mission: None when it does, else what it holds instead.

    The mission is downloaded and compared item for item as ``family``'s autopilot stores items (ArduPilot's
    home at seq 0 aside). It holds the plan when its items are the plan's, or end with the plan's after
    items of its own before them (a take-off and a transit added for the flight). A download that fails
    raises LinkError."""
    client = MissionClient(link.send, link.recv, ts, tc, cfg or ProtocolConfig())
    got = client.download()
    if family == ARDUPILOT:
        got = got[1:]
    n = len(expected)
    if len(got) < n:
        return f"it holds another mission ({len(got)} items; the plan has {n})"
    diff = compare_readback(list(expected), got[len(got) - n:], family)
    if diff:
        return f"it holds another mission ({len(got)} items): " + "; ".join(diff[:2])
    return None


def upload_and_verify(link: Link, vid: str, items: list[MissionItem], home: tuple[float, float, float],
                      cfg: ProtocolConfig, sysid: int | None, heartbeat_s: float, attempts: int,
                      progress=None, ready_s: float = DEFAULT_READY_TIMEOUT_S,
                      extras: dict[int, list[MissionItem]] | None = None, param_check=None) -> VehicleResult:
    """Upload one vehicle's mission, read it back and compare item for item.

    Waits (at most ``ready_s``) for a vehicle that is still starting, and retries its "no space yet"
    refusal within that time. ArduPilot keeps home at seq 0: the upload then starts with a home item
    and the read-back ignores what the vehicle reports at seq 0. Success needs MAV_MISSION_ACCEPTED
    *and* a read-back equal to what was sent (compared as the autopilot stores items).

    ``param_check(vid, read) -> problem or None``, when given, runs before the transfer with ``read(name)``
    reading one of the vehicle's parameters; a problem fails the vehicle at Stage.PARAMETERS, nothing sent.
    """
    res = VehicleResult(vid, link.url)
    note = (lambda text: progress.note(vid, text)) if progress is not None and hasattr(progress, "note") else None
    try:
        hb = link.heartbeat(heartbeat_s, sysid)
        t_hb = time.monotonic()
        hb = link.wait_ready(hb, ready_s, sysid, note)
        res.extra["ready_wait_s"] = round(time.monotonic() - t_hb, 2)
        res.sysid = hb.get_srcSystem()
        res.extra["autopilot"] = int(hb.autopilot)
        family = autopilot_family(hb)
        if param_check is not None:
            problem = param_check(vid, lambda name: read_param(link, res.sysid, hb.get_srcComponent(), name,
                                                               bytewise=family == PX4))
            if problem:
                res.stage, res.error = Stage.PARAMETERS, problem
                return res
        if family == PX4:
            problem = px4_preflight(link, res.sysid, hb.get_srcComponent(), items)
            if problem:
                res.stage, res.error = Stage.PREFLIGHT, problem
                return res
        sent = ([home_item(home)] if family == ARDUPILOT else []) + list(items)
        res.items = len(sent)
        _Transfer(link, vid, res, cfg, hb.get_srcComponent(), family, progress, note,
                  t_hb + ready_s, ready_s).run(sent, attempts)
        if res.ok and extras:
            _upload_extras(link, res, cfg, hb.get_srcComponent(), family, extras, attempts)
    except LinkError as e:
        res.error = str(e)
    return res


# fence / rally upload refusals another attempt cannot change: MAV_MISSION_UNSUPPORTED, _NO_SPACE. Any other
# (ArduPilot's MAV_MISSION_ERROR when a lossy link breaks the transfer up) costs one of the attempts
FENCE_FINAL_CODES = frozenset({3, 4})


def _upload_extras(link: Link, res: VehicleResult, cfg: ProtocolConfig, comp: int, family: str,
                   extras: dict[int, list[MissionItem]], attempts: int) -> None:
    """The geofence and the rally points after the mission, each uploaded and read back (compare_geofence)
    within ``attempts`` whole transfers; a failure fails the vehicle at Stage.FENCE / Stage.RALLY. Only
    ArduPilot and PX4 are sent them: another autopilot is reported as not sent."""
    import dataclasses

    from .fencing import MAV_MISSION_TYPE_FENCE, compare_geofence

    for mtype, items in extras.items():
        name, stage = ("fence", Stage.FENCE) if mtype == MAV_MISSION_TYPE_FENCE else ("rally", Stage.RALLY)
        if family not in (ARDUPILOT, PX4):
            res.extra[name] = (f"not sent: the autopilot (MAV_AUTOPILOT {res.extra.get('autopilot')}) is neither "
                               "ArduPilot nor PX4")
            continue
        c2 = dataclasses.replace(cfg, mission_type=mtype)
        last: MissionTransferError | None = None
        for _ in range(attempts):
            client = MissionClient(link.send, link.recv, res.sysid, comp, c2)
            try:
                try:
                    client.upload(items)
                except MissionTransferError as e:
                    if not e.outcome_unknown:
                        raise
                    # every item went across but the verdict was lost (ArduPilot answers a repeated last item
                    # with MAV_MISSION_ERROR): the read-back decides, as for the mission
                diff = compare_geofence(items, client.download())
                if diff:
                    raise ReadbackMismatch(f"read-back differs: {'; '.join(diff[:3])}")
                res.extra[name] = f"verified ({len(items)} item{'' if len(items) == 1 else 's'})"
                last = None
                break
            except MissionTransferError as e:
                last = e
                if e.code in FENCE_FINAL_CODES:
                    break  # the vehicle cannot take this fence at all: another attempt will not change that
            finally:
                res.retries += client.stats.retries
        if last is not None:
            res.ok, res.stage, res.error = False, stage, f"{name}: {last}"
            return


@dataclass
class _Transfer:
    """The whole-transfer attempts of one vehicle's upload and read-back, recorded in ``res``."""

    link: Link
    vid: str
    res: VehicleResult
    cfg: ProtocolConfig
    comp: int
    family: str
    progress: object
    note: object
    t_ready: float
    ready_s: float

    def run(self, sent: list[MissionItem], attempts: int) -> None:
        res, last, a = self.res, None, 0
        on_item = (lambda k, n: self.progress(self.vid, "upload", k, n)) if self.progress else None
        while a < attempts:
            client = MissionClient(self.link.send, self.link.recv, res.sysid, self.comp, self.cfg, progress=on_item)
            try:
                self._attempt(client, sent)
                res.ok, res.stage = True, Stage.VERIFIED
                res.extra["transfer_attempts"] = a + 1
                return
            except MissionTransferError as e:
                last = e
                if e.code == MAV_MISSION_NO_SPACE and any("Only 0 items" in t for t in e.statustext):
                    if time.monotonic() < self.t_ready:
                        self._still_starting()
                        continue  # not an attempt: the vehicle was not ready
                    last = MissionTransferError(f"{e} - the vehicle is still starting: no mission store after "
                                                f"{self.ready_s:g} s", e.code)
                    break
                if not e.retryable:
                    break  # the vehicle refused the upload with a result code: retrying will not change it
                a += 1
            finally:  # the attempt's protocol retries and resent items, counted once whatever happened
                res.retries += client.stats.retries
                res.resent += client.stats.resent_items
                if client.stats.restarts:
                    res.extra["download_restarts"] = res.extra.get("download_restarts", 0) + client.stats.restarts
        res.error = str(last)

    def _attempt(self, client: MissionClient, sent: list[MissionItem]) -> None:
        """One upload and its read-back; raises MissionTransferError (ReadbackMismatch among them)."""
        res = self.res
        res.stage = Stage.UPLOAD
        t_up = time.monotonic()
        try:
            res.upload_s += client.upload(sent).seconds
        except MissionTransferError as e:
            if not e.outcome_unknown:
                raise
            # every item went across but the verdict was lost: the read-back below decides, and
            # only a vehicle holding exactly the plan counts (never the ACK alone, never a guess)
            res.upload_s += time.monotonic() - t_up
            res.extra["final_ack_lost"] = res.extra.get("final_ack_lost", 0) + 1
        res.stage = Stage.READ_BACK
        got = client.download()
        res.readback_s += client.stats.seconds
        verify_readback(sent, got, self.family)

    def _still_starting(self) -> None:
        if self.note:
            self.note("vehicle is still starting (its mission store is not up yet): waiting")
        time.sleep(STILL_STARTING_RETRY_S)
        self.res.extra["ready_wait_s"] = round(self.res.extra["ready_wait_s"] + STILL_STARTING_RETRY_S, 2)


def fleet_upload(jobs: list[tuple[str, str, list[MissionItem], tuple[float, float, float]]], cfg: ProtocolConfig,
                 sysids: dict[str, int], signing_key: bytes | None, heartbeat_s: float = 8.0,
                 attempts: int = DEFAULT_ATTEMPTS, progress=None, ready_s: float = DEFAULT_READY_TIMEOUT_S,
                 open_link=None, param_check=None) -> list[VehicleResult]:
    """Upload every vehicle's mission concurrently (one thread per vehicle). ``open_link(vid)``: its link
    (shared.LinkPool.open for vehicles behind one connection); by default a Link of its own to its URL."""
    results: dict[str, VehicleResult] = {}

    def run(vid, url, items, home, extras=None):
        try:
            link = open_link(vid) if open_link is not None else Link(url, signing_key)
        except LinkError as e:
            results[vid] = VehicleResult(vid, url, error=str(e))
            return
        try:
            results[vid] = upload_and_verify(link, vid, items, home, cfg, sysids.get(vid), heartbeat_s, attempts,
                                             progress, ready_s, extras, param_check)
        except Exception as e:  # noqa: BLE001 - a crashed worker is a failed vehicle, never a silent success
            crash = Crash.of(f"upload {vid}", e)
            results[vid] = VehicleResult(vid, url, error=f"internal error: {crash.summary}", crash=crash)
        finally:
            link.close()

    threads = [threading.Thread(target=run, args=j, daemon=True) for j in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return [results.get(j[0]) or VehicleResult(j[0], j[1], error="no result (worker did not finish)") for j in jobs]


_INT_PARAM_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}  # MAV_PARAM_TYPE -> struct format


def param_value(m, bytewise: bool) -> float:
    """A PARAM_VALUE's value. PX4 sends integer parameters byte-wise (the integer's bytes in the float
    field: MIS_TKO_LAND_REQ = 2 arrives as 2.8e-45); ArduPilot casts them to float."""
    fmt = _INT_PARAM_TYPES.get(int(m.param_type))
    if not bytewise or fmt is None:
        return float(m.param_value)
    raw = struct.pack("<f", m.param_value)
    return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])


def _param_exchange(link: Link, ts: int, msg, name: str, tries: int, timeout_s: float,
                    bytewise: bool) -> float | None:
    """Send ``msg`` (a PARAM_REQUEST_READ or PARAM_SET) until vehicle ``ts`` answers with PARAM_VALUE ``name``;
    the value it reports (None when it never comes)."""
    for _ in range(tries):
        link.send(msg)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = link.recv(end - time.monotonic())
            if m is None or m.get_type() != "PARAM_VALUE" or m.get_srcSystem() != ts:
                continue
            got = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            if got.rstrip("\x00") == name:
                return param_value(m, bytewise)
    return None


def read_param(link: Link, ts: int, tc: int, name: str, tries: int = 3, timeout_s: float = 1.0,
               bytewise: bool = False) -> float | None:
    """One parameter by name (PARAM_REQUEST_READ until its PARAM_VALUE); None when it never comes.
    ``bytewise``: the autopilot encodes integer parameters byte-wise (PX4)."""
    msg = mavlink2.MAVLink_param_request_read_message(ts, tc, name.encode(), -1)
    return _param_exchange(link, ts, msg, name, tries, timeout_s, bytewise)

MAV_CMD_NAV_LAND = 21
# the autopilot's action on a fence breach, by the scenario's mission.fence_action: ArduPlane FENCE_ACTION
# (0 report only, 1 RTL), PX4 GF_ACTION (1 warning, 3 return)
FENCE_ACTION_VALUES = {"rtl": {ARDUPILOT: 1, PX4: 3}, "report": {ARDUPILOT: 0, PX4: 1}}
ARDUPILOT_FENCE_POLYGON = 4  # FENCE_TYPE bit: inclusion/exclusion polygons and circles (the uploaded fence)


def set_param(link: Link, ts: int, tc: int, name: str, value: float, bytewise_int: bool = False,
              tries: int = 3, timeout_s: float = 1.0) -> float | None:
    """PARAM_SET until the vehicle's PARAM_VALUE echoes it; the value it reports (None: no answer).
    ``bytewise_int``: an INT32 parameter of an autopilot that sends integers byte-wise (PX4)."""
    if bytewise_int:
        raw, kind = struct.unpack("<f", struct.pack("<i", int(value)))[0], mavlink2.MAV_PARAM_TYPE_INT32
    else:
        raw, kind = float(value), mavlink2.MAV_PARAM_TYPE_REAL32
    msg = mavlink2.MAVLink_param_set_message(ts, tc, name.encode(), raw, kind)
    return _param_exchange(link, ts, msg, name, tries, timeout_s, bytewise_int)


def fence_state(link: Link, ts: int, tc: int, family: str, action: str, enable: bool) -> str:
    """Whether the autopilot will act on a breach of the uploaded fence with ``action`` ("rtl", "report"); with
    ``enable`` it is set so first. Returns what to report; raises LinkError when setting it failed."""
    want = FENCE_ACTION_VALUES[action][family]
    px4 = family == PX4
    names = {"GF_ACTION": want} if px4 else {"FENCE_ENABLE": 1, "FENCE_ACTION": want}
    now = {n: read_param(link, ts, tc, n, bytewise=px4) for n in names}
    ftype = None if px4 else read_param(link, ts, tc, "FENCE_TYPE")
    wrong = {n: v for n, v in now.items() if v is None or int(v) != names[n]}
    if ftype is not None and not int(ftype) & ARDUPILOT_FENCE_POLYGON:
        wrong["FENCE_TYPE"] = ftype
    if wrong and enable:
        for n in wrong:
            value = (int(ftype or 0) | ARDUPILOT_FENCE_POLYGON) if n == "FENCE_TYPE" else names[n]
            got = set_param(link, ts, tc, n, value, bytewise_int=px4)
            if got is None or int(got) != int(value):
                raise LinkError(f"{link.url}: vehicle {ts} did not take {n} = {value} (it says {got})")
        return f"enabled by start, breach action {action.upper()} ({', '.join(f'{n} {names[n]}' for n in names)})"
    if wrong:
        return ("NOT enabled: " + ", ".join(f"{n} {'unknown' if v is None else int(v)}" for n, v in wrong.items())
                + f" (breach action {action.upper()} needs " + ", ".join(f"{n} {v}" for n, v in names.items())
                + (f", FENCE_TYPE with bit {ARDUPILOT_FENCE_POLYGON}" if not px4 else "")
                + "): the autopilot will not act on a breach; --enable-fence sets it")
    return f"enabled, breach action {action.upper()}"


def px4_preflight(link: Link, ts: int, tc: int, items: list[MissionItem]) -> str | None:
    """What PX4 would refuse at MISSION_START, found before the upload: a fixed-wing mission without a
    landing while MIS_TKO_LAND_REQ asks for one (1: takeoff, 2: landing, 3: both, 4: both or neither)."""
    if any(it.command == MAV_CMD_NAV_LAND for it in items):
        return None
    req = px4_landing_requirement(link, ts, tc)
    if req is None:
        return ("PX4 did not answer a read of MIS_TKO_LAND_REQ; with a landing requirement it refuses to start "
                "missions like these, which end in an exit leg without a landing")
    if req in LANDING_REQUIRED:
        return (f"PX4's MIS_TKO_LAND_REQ is {req}: it refuses to start a mission without a landing, and "
                "gcs-planner missions end in an exit leg. Set MIS_TKO_LAND_REQ to 0 on the vehicle (QGroundControl "
                "parameters, or `param set MIS_TKO_LAND_REQ 0` in the PX4 shell), then upload again")
    return None


LANDING_REQUIRED = (2, 3)  # MIS_TKO_LAND_REQ values that demand a landing


def px4_landing_requirement(link: Link, ts: int, tc: int) -> int | None:
    # patient: behind a busy telemetry stream (PX4's ground-station link sends hundreds of messages a second,
    # more in a sped-up simulation) the answer can take longer than a second to be read
    req = read_param(link, ts, tc, "MIS_TKO_LAND_REQ", tries=4, timeout_s=2.0, bytewise=True)
    return None if req is None else int(round(req))


MAV_MODE_FLAG_SAFETY_ARMED = 128
MISSION_RUNNING = "no ACK, but the heartbeat shows the mission running"
MISSION_MODE_NAME = {ARDUPILOT: "AUTO", PX4: "MISSION"}  # a heartbeat's mode (mavutil's names) flying the mission


def send_command(link: Link, ts: int, tc: int, cmd: int, params: list[float], tries: int = 3,
                 timeout_s: float = 1.5) -> tuple[int | None, list[str]]:
    """COMMAND_LONG until its COMMAND_ACK arrives; (MAV_RESULT or None, STATUSTEXTs seen meanwhile)."""
    said: list[str] = []
    for _ in range(tries):
        link.send(mavlink2.MAVLink_command_long_message(ts, tc, cmd, 0, *params))
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = link.recv(min(0.2, max(end - time.monotonic(), 0.001)))
            if m is None or m.get_srcSystem() != ts or m.get_type() not in ("COMMAND_ACK", "STATUSTEXT"):
                continue
            if m.get_type() == "STATUSTEXT":
                said.append(str(m.text))
            elif int(m.command) == cmd:
                return int(m.result), said
    return None, said


def result_text(code: int | None) -> str:
    if code is None:
        return "no ACK"
    e = mavlink2.enums["MAV_RESULT"].get(code)
    return e.name if e is not None else f"MAV_RESULT {code}"


class WrongMission(LinkError):
    """The vehicle holds another mission than the plan directory's (exit 4, nothing started)."""

    retryable = False


class StartPrep:
    """Phase one of a fleet start on one link: heartbeat, ready, armed (``arm``)."""

    def __init__(self, link: Link, sysid: int | None, heartbeat_s: float, arm: bool, arm_timeout_s: float = 30.0,
                 ready_s: float = DEFAULT_READY_TIMEOUT_S, expect: list[MissionItem] | None = None,
                 checked: threading.Barrier | None = None, fence: tuple[str, bool] | None = None) -> None:
        self.link = link
        hb = link.heartbeat(heartbeat_s, sysid)
        hb = link.wait_ready(hb, ready_s, sysid)
        self.ts, self.tc = hb.get_srcSystem(), hb.get_srcComponent()
        if expect is not None:  # the plan's mission on board, on every vehicle, before anything is armed
            problem = onboard_mission_problem(link, self.ts, self.tc, autopilot_family(hb), expect)
            if problem:
                raise WrongMission(f"{link.url}: vehicle {self.ts} does not hold the plan's mission: {problem}; "
                                   "nothing was started (upload this directory first)")
        if checked is not None:
            checked.wait(timeout=heartbeat_s + ready_s + 60)
        self.ardupilot = int(hb.autopilot) == MAV_AUTOPILOT_ARDUPILOTMEGA
        self.family = autopilot_family(hb)
        self.acks: dict[str, str] = {}
        self.said: list[str] = []
        lands = expect is not None and any(it.command == MAV_CMD_NAV_LAND for it in expect)
        if autopilot_family(hb) == PX4 and not lands:  # its landing requirement, before anything is armed
            req = px4_landing_requirement(link, self.ts, self.tc)
            if req in LANDING_REQUIRED:
                raise LinkError(f"{link.url}: PX4's MIS_TKO_LAND_REQ is {req}: it refuses to start a mission "
                                "without a landing; set it to 0 on the vehicle first")
        self.fence = None
        if fence is not None:  # the plan's fence uploaded: will the autopilot act on a breach? (before arming)
            if autopilot_family(hb) in (ARDUPILOT, PX4):
                self.fence = fence_state(link, self.ts, self.tc, autopilot_family(hb), *fence)
            else:
                self.fence = f"not checked: the autopilot (MAV_AUTOPILOT {int(hb.autopilot)}) takes no fence"
        armed = bool(int(hb.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)
        if armed:
            return
        if not arm:
            raise LinkError(f"{link.url}: vehicle {self.ts} is disarmed; arm it, or pass --arm to let start arm it")
        end = time.monotonic() + arm_timeout_s
        while True:  # pre-arm checks pass a few seconds after the EKF is up: retry a refusal until the timeout
            res, said = send_command(link, self.ts, self.tc, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                     [1, 0, 0, 0, 0, 0, 0])
            self.said += said
            self.acks["ARM"] = result_text(res)
            if res == 0 or res is None or time.monotonic() > end:
                break
            time.sleep(1.0)
        if res != 0:
            reason = next((t for t in reversed(self.said) if "rm" in t or "PreArm" in t), "")
            raise LinkError(f"{link.url}: vehicle {self.ts} refused to arm: {self.acks['ARM']}"
                            + (f" ({reason})" if reason else ""))

    def _mission_running(self, timeout_s: float = 3.0) -> bool:
        """A heartbeat of the vehicle within ``timeout_s`` that reports it armed and flying its mission (ArduPilot:
        AUTO; PX4: AUTO.MISSION)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self.link.recv(0.2)
            if m is None or m.get_type() != "HEARTBEAT" or m.get_srcSystem() != self.ts:
                continue
            running = MISSION_MODE_NAME.get(self.family) == mavutil.mode_string_v10(m)
            if running and int(m.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED:
                return True
        return False

    def go(self) -> dict:
        """Phase two: AUTO (ArduPilot) and MAV_CMD_MISSION_START, each acknowledged; a MISSION_START whose
        answer never came counts when the vehicle's heartbeat then shows it armed and flying its mission."""
        cmds = []
        if self.ardupilot:
            cmds.append(("DO_SET_MODE AUTO", mavlink2.MAV_CMD_DO_SET_MODE, [1, ARDUPLANE_MODE_AUTO, 0, 0, 0, 0, 0]))
        cmds.append(("MISSION_START", mavlink2.MAV_CMD_MISSION_START, [0, 0, 0, 0, 0, 0, 0]))
        for name, cmd, p in cmds:
            res, said = send_command(self.link, self.ts, self.tc, cmd, p)
            self.said += said
            self.acks[name] = result_text(res)
            if res is None and name == "MISSION_START" and self._mission_running():
                # the answer lost (a lossy or backed-up link) but the vehicle says it flies the mission
                self.acks[name] = MISSION_RUNNING
        return {"sysid": self.ts, "acks": self.acks,
                "ok": all(v in ("MAV_RESULT_ACCEPTED", MISSION_RUNNING) for v in self.acks.values()),
                "statustext": self.said[-5:], **({} if self.fence is None else {"fence": self.fence})}


def start_mission(link: Link, sysid: int | None, heartbeat_s: float, barrier: threading.Barrier | None,
                  arm: bool = False, ready_s: float = DEFAULT_READY_TIMEOUT_S, expect: list[MissionItem] | None = None,
                  checked: threading.Barrier | None = None, fence: tuple[str, bool] | None = None,
                  when=None, abort: threading.Event | None = None) -> dict:
    """Ready, holding the plan's mission (``expect``, when given) and with ``arm`` armed on every link
    first (``checked``: every vehicle's mission checked before any is armed); then, all together, AUTO
    (ArduPilot) and MAV_CMD_MISSION_START; reports each COMMAND_ACK. ``when``: a function giving the
    time.monotonic() instant to start at once every vehicle is through (a take-off schedule), waited for
    unless ``abort`` is set first (then nothing is sent: {"ok": False, "started": False})."""
    prep = StartPrep(link, sysid, heartbeat_s, arm, ready_s=ready_s, expect=expect, checked=checked, fence=fence)
    if barrier is not None:
        barrier.wait(timeout=heartbeat_s + ready_s + 35)
    if when is not None:
        at = when()
        while time.monotonic() < at:  # the link read meanwhile (its backlog would delay the start's ACKs)
            if abort is not None and abort.is_set():
                return {"sysid": prep.ts, "ok": False, "started": False, "acks": prep.acks,
                        "error": "not started: the start was aborted before its take-off time"}
            link.recv(min(0.2, max(at - time.monotonic(), 0.001)))
    res = prep.go()
    res["started"] = True
    res["started_unix_s"] = round(time.time(), 3)
    return res


def read_all_params(link: Link, ts: int, tc: int, bytewise: bool = False, timeout_s: float = 60.0,
                    quiet_s: float = 1.0, progress=None) -> dict[str, tuple[float, int]]:
    """Every parameter of vehicle ``ts``: PARAM_REQUEST_LIST, then each index still missing asked for by
    PARAM_REQUEST_READ (by index), round after round, until all ``param_count`` are in or ``timeout_s`` passes.
    A round ends when nothing new has come for ``quiet_s``; a lossy link only makes the rounds more. Returns
    name -> (value, MAV_PARAM_TYPE); raises LinkError naming how many are missing."""
    got: dict[int, tuple[str, float, int]] = {}
    by_name: dict[str, tuple[float, int]] = {}
    count: int | None = None
    end = time.monotonic() + timeout_s
    link.send(mavlink2.MAVLink_param_request_list_message(ts, tc))
    rounds = 0
    while time.monotonic() < end:
        last_new = time.monotonic()
        while time.monotonic() - last_new < quiet_s and time.monotonic() < end:
            m = link.recv(0.1)
            if m is None or m.get_type() != "PARAM_VALUE" or m.get_srcSystem() != ts:
                continue
            name = (m.param_id if isinstance(m.param_id, str) else m.param_id.decode()).rstrip("\x00")
            count = int(m.param_count) if m.param_count else count
            value = param_value(m, bytewise)
            by_name[name] = (value, int(m.param_type))
            idx = int(m.param_index)
            if idx != 0xFFFF and idx not in got:
                got[idx] = (name, value, int(m.param_type))
                last_new = time.monotonic()
                if progress is not None and count:
                    progress(len(got), count)
        if count is not None and len(got) >= count:
            return by_name
        rounds += 1
        if count is None:  # not one answer yet: ask for the whole list again
            link.send(mavlink2.MAVLink_param_request_list_message(ts, tc))
            continue
        for idx in [i for i in range(count) if i not in got][:50]:  # a batch of the missing, by index
            link.send(mavlink2.MAVLink_param_request_read_message(ts, tc, b"", idx))
    missing = "all" if count is None else f"{count - len(got)} of {count}"
    raise LinkError(f"parameters of system {ts}: {missing} still missing after {timeout_s:g} s ({rounds} rounds)")


def read_air(link: Link, ts: int, tc: int, timeout_s: float = 5.0) -> dict:
    """The vehicle's barometer: SCALED_PRESSURE (static pressure, the sensor's temperature) with where it was
    taken (GLOBAL_POSITION_INT: altitude above mean sea level and above home), each message asked for by
    MAV_CMD_REQUEST_MESSAGE once a second until it comes or ``timeout_s`` passes. Returns
    press_abs_hpa, temperature_c, alt_amsl_m, relative_alt_m (None where the vehicle sent nothing)."""
    want = {"SCALED_PRESSURE": mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE,
            "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
    got: dict[str, object] = {}
    end = time.monotonic() + timeout_s
    asked = 0.0
    while time.monotonic() < end and len(got) < len(want):
        if time.monotonic() - asked >= 1.0:
            for name, mid in want.items():
                if name not in got:
                    link.send(mavlink2.MAVLink_command_long_message(ts, tc, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, mid,
                                                                    0, 0, 0, 0, 0, 0))
            asked = time.monotonic()
        m = link.recv(0.1)
        if m is not None and m.get_type() in want and m.get_srcSystem() == ts:
            got[m.get_type()] = m
    sp, gp = got.get("SCALED_PRESSURE"), got.get("GLOBAL_POSITION_INT")
    return {"press_abs_hpa": None if sp is None else round(float(sp.press_abs), 3),
            "temperature_c": None if sp is None else round(sp.temperature / 100.0, 2),
            "alt_amsl_m": None if gp is None else round(gp.alt / 1000.0, 2),
            "relative_alt_m": None if gp is None else round(gp.relative_alt / 1000.0, 2)}
