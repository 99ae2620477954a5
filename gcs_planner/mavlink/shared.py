"""Several vehicles behind one MAVLink connection (a router's port, a multipoint radio), told apart by
system id.

A :class:`SharedLink` opens the connection once and runs one reader thread that hands every message
to the :class:`LinkView` of the system that sent it; a view has the interface of a
:class:`~gcs_planner.mavlink.link.Link` (``send``, ``recv``, ``poll``, ``heartbeat``, ``wait_ready``,
``close``), so the mission protocol, the start and the follower run on it unchanged, each seeing its
own vehicle only. What is sent goes out on the one connection: over ``udpin`` pymavlink sends to every
address it has heard from (each vehicle ignores what is addressed to another, by ``target_system``);
over ``udpout``, TCP or a serial port the router or radio delivers it.

:class:`LinkPool` decides, for a fleet's ``--link`` and ``--sysid`` options, which vehicles share a
connection (the same URL) and opens a view for those, a plain Link for the others.
"""

from __future__ import annotations

import select
import threading
import time
from collections import deque

from ..errors import LinkError, UsageError
from .link import GCS_SYSID, Link, WaitsReady, vehicle_heartbeat

QUEUE_MAX = 20_000  # messages kept for a view that is not reading (a vehicle's telemetry for a minute or so)


class SharedLink:
    """One connection, many vehicles: messages routed to each system id's view."""

    def __init__(self, url: str, signing_key: bytes | None = None, dialect: str = "ardupilotmega") -> None:
        self.url = url
        self.link = Link(url, signing_key, dialect=dialect)
        self.conn = self.link.conn
        self._views: dict[int, LinkView] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.seen: dict[int, float] = {}  # system id -> host time of its last message
        self._reader = threading.Thread(target=self._read, daemon=True, name=f"shared-link {url}")
        self._reader.start()

    def view(self, sysid: int) -> LinkView:
        with self._lock:
            if sysid in self._views:
                raise UsageError(f"{self.url}: system {sysid} is given to two vehicles")
            v = self._views[sysid] = LinkView(self, sysid)
            return v

    def send(self, msg) -> None:
        self.link.send(msg)

    def _read(self) -> None:
        """Wait for input outside the lock, parse under it: pymavlink's UDP server adds the address of every
        sender to the set its write iterates, so reading and sending must not run at once."""
        fd = getattr(self.conn, "fd", None)
        while not self._stop.is_set():
            try:
                if fd is not None:
                    select.select([fd], [], [], 0.1)
                else:
                    time.sleep(0.005)
                while True:
                    with self.link.lock:
                        m = self.conn.recv_match(blocking=False)
                    if m is None:
                        break
                    self._route(m)
            except (OSError, ValueError):  # the connection was closed under the reader
                if self._stop.is_set():
                    return
                time.sleep(0.05)

    def _route(self, m) -> None:
        if m.get_type() == "BAD_DATA":
            return
        sysid = m.get_srcSystem()
        self.seen[sysid] = time.monotonic()
        view = self._views.get(sysid)
        if view is not None:
            view._put(m)

    def _drop(self, sysid: int) -> None:
        with self._lock:
            self._views.pop(sysid, None)

    def close(self) -> None:
        self._stop.set()
        self._reader.join(timeout=1.0)
        self.link.close()


class LinkView(WaitsReady):
    """One vehicle's side of a SharedLink: what its system sent, and a way to send to it."""

    def __init__(self, hub: SharedLink, sysid: int) -> None:
        self.hub = hub
        self.sysid = sysid
        self.url = f"{hub.url} (system {sysid})"
        self._q: deque = deque(maxlen=QUEUE_MAX)
        self._cond = threading.Condition()
        self._closed = False

    @property
    def conn(self):  # signing state and the like, for messages about the connection
        return self.hub.conn

    def _put(self, m) -> None:
        with self._cond:
            self._q.append(m)
            self._cond.notify()

    def send(self, msg) -> None:
        self.hub.send(msg)

    def recv(self, timeout: float) -> object | None:
        end = time.monotonic() + max(timeout, 0.001)
        with self._cond:
            while not self._q:
                left = end - time.monotonic()
                if left <= 0 or self._closed:
                    return None
                self._cond.wait(left)
            return self._q.popleft()

    def poll(self) -> object | None:
        with self._cond:
            return self._q.popleft() if self._q else None

    def heartbeat(self, timeout_s: float, sysid: int | None = None) -> object:
        """This system's next vehicle heartbeat (``sysid``, when given, must be this view's)."""
        if sysid is not None and sysid != self.sysid:
            raise LinkError(f"{self.url}: asked for system {sysid} on the view of system {self.sysid}")
        return vehicle_heartbeat(self, timeout_s, self.sysid, self.hub.seen)

    def _recv_heartbeat(self, timeout: float) -> object | None:
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            m = self.recv(left)
            if m is not None and m.get_type() == "HEARTBEAT":
                return m
        return None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self.hub._drop(self.sysid)


class LinkPool:
    """The links of a fleet's ``--link VEHICLE=URL`` and ``--sysid VEHICLE=N``: one connection for all
    vehicles given the same URL (each then needs its --sysid), a connection of its own for the others."""

    def __init__(self, links: dict[str, str], sysids: dict[str, int], signing_key: bytes | None = None,
                 dialect: str = "ardupilotmega") -> None:
        self.links, self.sysids, self.key, self.dialect = dict(links), dict(sysids), signing_key, dialect
        by_url: dict[str, list[str]] = {}
        for vid, url in self.links.items():
            by_url.setdefault(url, []).append(vid)
        self.shared_urls = {url: vids for url, vids in by_url.items() if len(vids) > 1}
        problems = []
        for url, vids in self.shared_urls.items():
            missing = [v for v in vids if v not in self.sysids]
            if missing:
                problems.append(f"vehicles {', '.join(vids)} share {url}: give --sysid VEHICLE=N for "
                                f"{', '.join(missing)} (on a shared link a vehicle is known by its system id)")
            ids = [self.sysids[v] for v in vids if v in self.sysids]
            dup = sorted({i for i in ids if ids.count(i) > 1})
            if dup:
                problems.append(f"vehicles on {url} share system id {', '.join(map(str, dup))}")
            if GCS_SYSID in ids:
                problems.append(f"system id {GCS_SYSID} on {url} is gcs-planner's own")
        if problems:
            raise UsageError("; ".join(problems))
        self._hubs: dict[str, SharedLink] = {}
        self._lock = threading.Lock()

    def shared(self, vid: str) -> bool:
        return self.links[vid] in self.shared_urls

    def open(self, vid: str):
        """A Link for ``vid`` (a LinkView when it shares its URL); LinkError when it cannot be opened."""
        url = self.links[vid]
        if url not in self.shared_urls:
            return Link(url, self.key, dialect=self.dialect)
        with self._lock:
            hub = self._hubs.get(url)
            if hub is None:
                hub = self._hubs[url] = SharedLink(url, self.key, self.dialect)
            return hub.view(self.sysids[vid])

    def close(self) -> None:
        """Close the shared connections (each vehicle closes its own view; a Link of its own, itself)."""
        with self._lock:
            hubs, self._hubs = list(self._hubs.values()), {}
        for hub in hubs:
            hub.close()

    def __enter__(self) -> LinkPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
