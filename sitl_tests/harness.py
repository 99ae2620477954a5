"""Test helpers: an in-memory link with a virtual clock, a lossy UDP proxy, and a session's share of the
processor."""

from __future__ import annotations

import heapq
import random
import socket
import threading
import time
from collections import deque

from pymavlink.dialects.v20 import common as mavlink2


class VirtualLink:
    """Client <-> MissionServer through MAVLink bytes, with a virtual clock (no sockets, no sleeping).

    Every message is packed by the sender and parsed by the receiver, so real MAVLink 2 frames are
    exchanged. recv() advances the virtual clock to the next event (a server timeout) or the deadline.
    """

    def __init__(self, server_factory, gcs=(255, 190)) -> None:
        self.now = 0.0
        self.to_client: deque = deque()
        self.c_mav = mavlink2.MAVLink(None, srcSystem=gcs[0], srcComponent=gcs[1])
        self.s_mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.c_parse = mavlink2.MAVLink(None)
        self.s_parse = mavlink2.MAVLink(None)
        self.server = server_factory(self._server_send, self.clock)
        self.sent_by_client: list[str] = []

    def clock(self) -> float:
        return self.now

    def _server_send(self, msg) -> None:
        for m in self.c_parse.parse_buffer(msg.pack(self.s_mav)) or []:
            self.to_client.append(m)

    def send(self, msg) -> None:
        self.sent_by_client.append(msg.get_type())
        for m in self.s_parse.parse_buffer(msg.pack(self.c_mav)) or []:
            self.server.handle(m)

    def recv(self, timeout: float):
        deadline = self.now + timeout
        while not self.to_client:
            # the server's next re-request, if one is due before the deadline
            srv = self.server
            nxt = srv.last_request + srv.item_timeout_s + 1e-9 if srv.incoming is not None else float("inf")
            if nxt <= deadline and nxt > self.now:
                self.now = nxt
                self.server.poll()
                continue
            self.now = deadline
            return None
        return self.to_client.popleft()


class LossyProxy:
    """UDP proxy between a client (sending to ``listen``) and a server at ``target``.

    Drops ``drop`` of the datagrams in each direction, duplicates ``dup`` and holds back
    ``reorder`` of them until the next one has passed (reordering).
    """

    def __init__(self, listen_port: int, target_port: int, drop=0.3, dup=0.05, reorder=0.1, seed=0) -> None:
        self.rng = random.Random(seed)
        self.drop, self.dup, self.reorder = drop, dup, reorder
        self.sock_c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock_c.bind(("127.0.0.1", listen_port))
        self.sock_s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock_s.bind(("127.0.0.1", 0))
        self.target = ("127.0.0.1", target_port)
        self.client_addr = None
        self.stats = {"passed": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._stop = threading.Event()
        self._held = {0: None, 1: None}
        self.threads = [threading.Thread(target=self._pump, args=(self.sock_c, 0), daemon=True),
                        threading.Thread(target=self._pump, args=(self.sock_s, 1), daemon=True)]

    def start(self) -> LossyProxy:
        for t in self.threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for s in (self.sock_c, self.sock_s):
            s.close()

    def _out(self, direction: int, data: bytes) -> None:
        try:
            if direction == 0:
                self.sock_s.sendto(data, self.target)
            elif self.client_addr is not None:
                self.sock_c.sendto(data, self.client_addr)
        except OSError:  # the proxy was stopped while a datagram was on its way
            pass

    def _pump(self, sock, direction: int) -> None:
        sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            if direction == 0:
                self.client_addr = addr
            r = self.rng.random()
            if r < self.drop:
                self.stats["dropped"] += 1
                continue
            held = self._held[direction]
            if held is None and self.rng.random() < self.reorder:
                self._held[direction] = data
                self.stats["reordered"] += 1
                continue
            self._out(direction, data)
            self.stats["passed"] += 1
            if self.rng.random() < self.dup:
                self._out(direction, data)
                self.stats["duplicated"] += 1
            if held is not None:
                self._out(direction, held)
                self._held[direction] = None


def split_frames(buf: bytearray) -> list[bytes]:
    """Complete MAVLink 1/2 frames at the start of ``buf`` (removed from it); garbage before a frame is dropped."""
    out = []
    while buf:
        if buf[0] not in (0xFD, 0xFE):
            nxt = [i for i in (buf.find(b"\xfd"), buf.find(b"\xfe")) if i >= 0]
            if not nxt:
                buf.clear()
                break
            del buf[:min(nxt)]
            continue
        if len(buf) < 3:
            break
        n = buf[1]
        if buf[0] == 0xFD:
            size = 12 + n + (13 if len(buf) > 2 and buf[2] & 0x01 else 0)
        else:
            size = 8 + n
        if len(buf) < size:
            break
        out.append(bytes(buf[:size]))
        del buf[:size]
    return out


class FrameFaultProxy:
    """MAVLink-frame-level fault injector: UDP towards the client, TCP towards a vehicle (e.g. ArduPlane SITL).

    Every frame, in each direction independently, is dropped with ``drop``; the others are delayed by
    5-80 ms with ``delay`` (so they arrive after later frames: reordering) and sent twice with ``dup``.
    The client connects with ``udpout:127.0.0.1:<listen_port>``.
    """

    def __init__(self, listen_port: int, tcp_port: int, drop=0.3, dup=0.05, delay=0.1, delay_ms=(5, 80),
                 seed=0) -> None:
        self.rng = random.Random(seed)
        self.drop, self.dup, self.delay, self.delay_ms = drop, dup, delay, delay_ms
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", listen_port))
        self.tcp_port = tcp_port
        self.tcp = socket.create_connection(("127.0.0.1", tcp_port), timeout=5)
        self.client = None
        self.stats = {"frames": 0, "from_vehicle": 0, "dropped": 0, "duplicated": 0, "delayed": 0}
        self._stop = threading.Event()
        self._queue: list = []
        self._cv = threading.Condition()
        self._seq = 0
        self.threads = [threading.Thread(target=f, daemon=True) for f in (self._from_client, self._from_vehicle,
                                                                          self._sender)]

    def start(self, wait_vehicle_s: float = 30.0) -> FrameFaultProxy:
        """Start, and wait until the vehicle's side delivers frames: SITL takes a new TCP client only once it
        has noticed the previous one leave. Raises when the vehicle stays silent, so that a harness problem
        is not reported as the client's; ``stats["vehicle_wait_s"]`` says how long it took."""
        t0 = time.monotonic()
        for t in self.threads:
            t.start()
        end = t0 + wait_vehicle_s
        while self.stats["from_vehicle"] == 0 and time.monotonic() < end:
            time.sleep(0.05)
        self.stats["vehicle_wait_s"] = round(time.monotonic() - t0, 2)
        if self.stats["from_vehicle"] == 0:
            self.stop()
            raise RuntimeError(f"FrameFaultProxy: TCP port {self.tcp_port} sent no frame within "
                               f"{wait_vehicle_s:g} s ({self.stats})")
        return self

    def stop(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        for s in (self.udp, self.tcp):
            try:
                s.close()
            except OSError:
                pass

    def _emit(self, to_vehicle: bool, frame: bytes) -> None:
        try:
            if to_vehicle:
                self.tcp.sendall(frame)
            elif self.client is not None:
                self.udp.sendto(frame, self.client)
        except OSError:
            pass

    def _route(self, to_vehicle: bool, frame: bytes) -> None:
        with self._cv:
            self.stats["frames"] += 1
            self.stats["from_vehicle"] += 0 if to_vehicle else 1
            r = self.rng.random()
            if r < self.drop:
                self.stats["dropped"] += 1
                return
            copies = 2 if self.rng.random() < self.dup else 1
            self.stats["duplicated"] += copies - 1
            for _ in range(copies):
                wait = 0.0
                if self.rng.random() < self.delay:
                    wait = self.rng.uniform(*self.delay_ms) / 1000.0
                    self.stats["delayed"] += 1
                self._seq += 1
                heapq.heappush(self._queue, (time.monotonic() + wait, self._seq, to_vehicle, frame))
            self._cv.notify()

    def _sender(self) -> None:
        while not self._stop.is_set():
            with self._cv:
                if not self._queue:
                    self._cv.wait(0.1)
                    continue
                due = self._queue[0][0] - time.monotonic()
                if due > 0:
                    self._cv.wait(due)
                    continue
                _, _, to_vehicle, frame = heapq.heappop(self._queue)
            self._emit(to_vehicle, frame)

    def _from_client(self) -> None:
        self.udp.settimeout(0.1)
        while not self._stop.is_set():
            try:
                data, addr = self.udp.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self.client = addr
            for f in split_frames(bytearray(data)):
                self._route(True, f)

    def _from_vehicle(self) -> None:
        buf = bytearray()
        self.tcp.settimeout(0.1)
        while not self._stop.is_set():
            try:
                data = self.tcp.recv(65536)
            except (TimeoutError, OSError):
                continue
            if not data:
                self.stats["vehicle_closed_at"] = time.monotonic()
                return
            buf += data
            for f in split_frames(buf):
                self._route(False, f)


def set_session_niceness(niceness: int) -> bool:
    """Give this process's whole session (its autogroup) a niceness: under Linux's autogroup scheduling the
    processor is shared between sessions first, and a process's own nice acts only inside its session.
    Lowering it below 0 needs root (CAP_SYS_NICE). False where there is no autogroup or it is not allowed."""
    try:
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(niceness))
        return True
    except OSError:
        return False
