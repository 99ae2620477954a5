"""A small UDP router on loopback: several vehicles behind one ground-station port, as mavlink-router or
MAVProxy put a fleet behind one (``gcs-planner practice --shared-port``).

One socket on ``127.0.0.1:PORT``. Every datagram from a vehicle's port goes to every client heard from in
the last ``client_timeout_s`` (so that `start` and `fly`, or `fly` and a GCS, can each be a ``udpout``
client of the one port at once); every datagram from a client goes to every vehicle, which keeps what
is addressed to its system id (``target_system``) and ignores the rest. It parses nothing: MAVLink
frames pass whole, signed or not.
"""

from __future__ import annotations

import socket
import threading
import time

CLIENT_TIMEOUT_S = 30.0


class UdpRouter:
    def __init__(self, port: int, vehicle_ports: list[int], client_timeout_s: float = CLIENT_TIMEOUT_S,
                 host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.host = host
        self.vehicles = {(host, p) for p in vehicle_ports}
        self.client_timeout_s = client_timeout_s
        self.clients: dict[tuple, float] = {}
        self.forwarded = {"to_clients": 0, "to_vehicles": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"router :{self.port}")

    def start(self) -> UdpRouter:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()

    def __enter__(self) -> UdpRouter:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            now = time.monotonic()
            if addr in self.vehicles:
                targets = [c for c, seen in self.clients.items() if now - seen <= self.client_timeout_s]
                key = "to_clients"
            else:
                self.clients[addr] = now
                targets = list(self.vehicles)
                key = "to_vehicles"
            for t in targets:
                try:
                    self.sock.sendto(data, t)
                    self.forwarded[key] += 1
                except OSError:
                    pass  # a client gone away: it ages out
