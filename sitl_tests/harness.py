"""Test helpers: an in-memory link with a virtual clock, and a lossy UDP proxy."""

from __future__ import annotations

import random
import socket
import threading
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
        if direction == 0:
            self.sock_s.sendto(data, self.target)
        elif self.client_addr is not None:
            self.sock_c.sendto(data, self.client_addr)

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
