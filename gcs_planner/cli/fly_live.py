"""What the operator has while `fly` runs: the controls (abort one aircraft or all with RTL, hand one back) from
the terminal and from the live page, and the live page itself (`fly --serve`): the plan's mission page with
the aircraft's live positions, predicted errors, commanded airspeeds, modes and the closest predicted pair,
pushed by Server-Sent Events from a real HTTP server; its controls need the token `fly` prints."""

from __future__ import annotations

import hmac
import json
import math
import secrets
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from ..errors import UsageError

ACTIONS = {"rtl": "return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH); nothing more is commanded to it",
           "hand_back": "its planned airspeed commanded once, then nothing more: the autopilot flies it as planned"}
EVENT_PERIOD_S = 0.5  # the live page's updates


class Operator:
    """The operator's actions, from any thread: each journalled ("op") and handed to the vehicle's follower,
    which sends it and journals the answer ("op_sent", "op_ack")."""

    def __init__(self, states: dict, journal, say=None) -> None:
        self.states = states
        self.journal = journal
        self.say = say or (lambda text: None)
        self.lock = threading.Lock()
        self.seen: dict[str, int] = {}  # vehicle -> operator results already reported

    def act(self, action: str, vehicle: str, by: str) -> dict:
        action = {"hand": "hand_back", "handback": "hand_back", "abort": "rtl"}.get(action, action)
        if action not in ACTIONS:
            return {"ok": False, "error": f"unknown action {action!r} (one of {', '.join(ACTIONS)})"}
        vids = list(self.states) if vehicle == "all" else [vehicle]
        unknown = [v for v in vids if v not in self.states]
        if unknown:
            return {"ok": False, "error": f"no vehicle {unknown[0]!r} (the plan has {', '.join(self.states)})"}
        with self.lock:
            for v in vids:
                self.journal.write("op", action=action, v=v, by=by)
                self.states[v].requests.append(action)
        self.say(f"{action} {', '.join(vids)}: sent to the follower ({by})")
        return {"ok": True, "action": action, "vehicles": vids}

    def answers(self) -> list[str]:
        """The operator results that came in since the last call, as lines for the terminal."""
        lines = []
        for v, st in self.states.items():
            n = self.seen.get(v, 0)
            for r in st.op_results[n:]:
                lines.append(f"{r['action']} {v}: {r['result']}" + (f" (mode now {st.mode})" if st.mode else ""))
            self.seen[v] = len(st.op_results)
        return lines


def terminal_controls(op: Operator, stop: threading.Event, stream=None) -> threading.Thread:
    """Read the operator's commands from stdin, one a line: ``rtl VEHICLE|all``, ``hand VEHICLE|all``, ``help``."""
    stream = stream or sys.stdin

    def read() -> None:
        while not stop.is_set():
            try:
                line = stream.readline()
            except (OSError, ValueError):
                return
            if not line:
                return  # no terminal (end of input): the page's controls remain
            words = line.split()
            if not words:
                continue
            if words[0] == "help" or len(words) != 2:
                print("commands: rtl VEHICLE|all (abort: return to launch), hand VEHICLE|all (hand back: planned "
                      "airspeed, then no more commands)", file=sys.stderr, flush=True)
                continue
            res = op.act(words[0], words[1], "terminal")
            if not res["ok"]:
                print(f"error: {res['error']}", file=sys.stderr, flush=True)

    t = threading.Thread(target=read, daemon=True, name="fly-terminal")
    t.start()
    return t


def parse_serve(spec: str) -> tuple[str, int]:
    host, _, port = spec.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise UsageError(f"--serve {spec!r}: give [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= p <= 65535:
        raise UsageError(f"--serve {spec!r}: port {p} is not 0-65535")
    return host or "127.0.0.1", p


def snapshot(sc, states: dict, clock, closest) -> dict:
    """What the live page shows, now."""
    from ..mavlink.follow import FollowState

    now = clock.now()
    start = clock.start
    vs = {}
    for v, st in states.items():
        rec = {"status": st.status.value if isinstance(st.status, FollowState) else st.status, "mode": st.mode,
               "predicted_error_s": None if st.predicted_error_s is None else round(st.predicted_error_s, 2),
               "cmd_eas_mps": st.cmd_eas, "planned_eas_mps": round(st.track.planned_eas, 2),
               "arrival_error_s": None if st.arrival_t is None or start is None
               else round(st.arrival_t - start - st.track.required_s, 3),
               "ops": list(st.op_results), "error": st.error or None}
        if st.xy is not None:
            lon, lat = sc.frame.to_lonlat(float(st.xy[0]), float(st.xy[1]))
            rec.update(x=round(float(st.xy[0]), 3), y=round(float(st.xy[1]), 3), lon=float(lon), lat=float(lat),
                       alt_m=st.alt_m, fix_age_s=None if st.t is None else round((now - st.t) / clock.factor, 2))
        vs[v] = rec
    sep, pair = closest
    return {"mission_time_s": None if start is None else round(now - start, 2), "clock_by": clock.started_by or None,
            "vehicles": vs, "closest_pair": list(pair) if pair else None,
            "closest_predicted_m": None if not math.isfinite(sep) else round(sep, 1),
            "safety_distance_m": sc.mission.safety_distance_m, "unix_s": round(time.time(), 3)}


class LiveServer:
    """The live page on a real HTTP server (loopback unless told otherwise):

    - ``GET /``: the plan's mission page with the live layer; ``GET /state``: the snapshot as JSON;
    - ``GET /events``: Server-Sent Events, a snapshot every EVENT_PERIOD_S;
    - ``POST /control`` ``{"action": "rtl"|"hand_back", "vehicle": ID|"all"}`` with the token in the X-Token
      header: 403 without it."""

    def __init__(self, host: str, port: int, page_html: str, state_fn, op: Operator, token: str | None = None) -> None:
        self.token = token or secrets.token_urlsafe(18)
        self.state_fn = state_fn
        self.op = op
        self.page = inject_live(page_html).encode()
        self.closing = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *a) -> None:  # quiet: the terminal is the operator's
                pass

            def _send(self, code: int, body: bytes, ctype: str) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:  # noqa: N802 - http.server's name
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    self._send(200, server.page, "text/html; charset=utf-8")
                elif path == "/state":
                    self._send(200, json.dumps(server.state_fn()).encode(), "application/json")
                elif path == "/events":
                    self.send_response(200)
                    self.send_header("Content-Type", "text/event-stream")
                    self.send_header("Cache-Control", "no-store")
                    self.send_header("Connection", "close")
                    self.end_headers()
                    self.close_connection = True
                    try:
                        while not server.closing.is_set():
                            self.wfile.write(b"data: " + json.dumps(server.state_fn()).encode() + b"\n\n")
                            self.wfile.flush()
                            server.closing.wait(EVENT_PERIOD_S)
                    except OSError:
                        pass  # the page went away
                else:
                    self._send(404, b"not found", "text/plain")

            def do_POST(self) -> None:  # noqa: N802
                if self.path.split("?", 1)[0] != "/control":
                    self._send(404, b"not found", "text/plain")
                    return
                n = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(min(n, 10_000)) if n else b""
                given = self.headers.get("X-Token") or ""
                if not hmac.compare_digest(given.encode(), server.token.encode()):
                    self._send(403, json.dumps({"ok": False, "error": "the token `fly` printed is needed"}).encode(),
                               "application/json")
                    return
                try:
                    req = json.loads(body or b"{}")
                    res = server.op.act(str(req["action"]), str(req["vehicle"]), "page")
                except (ValueError, KeyError, TypeError):
                    res = {"ok": False, "error": 'give {"action": "rtl"|"hand_back", "vehicle": ID|"all"}'}
                self._send(200 if res["ok"] else 400, json.dumps(res).encode(), "application/json")

        try:
            self.httpd = ThreadingHTTPServer((host, port), Handler)
        except OSError as e:
            raise UsageError(f"--serve {host}:{port}: {e.strerror or e}") from None
        self.httpd.daemon_threads = True
        self.host, self.port = host, self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True,
                                       name="fly-serve")

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/#token={self.token}"

    def start(self) -> LiveServer:
        self.thread.start()
        return self

    def close(self) -> None:
        self.closing.set()
        threading.Thread(target=self.httpd.shutdown, daemon=True).start()  # never waited for: the exit must be quick
        self.httpd.socket.close()


def live_page_html(d: Path, sc) -> str:
    """The plan's mission page (mission.html, or made from the plan directory when it is missing)."""
    p = d / "mission.html"
    if p.exists():
        return p.read_text()
    from ..page import page_data, render

    return render(page_data(d, sc=sc))


LIVE_LAYER = """
<div id="livepanel" style="position:fixed;top:8px;right:8px;z-index:10;background:#fffffff0;border:1px solid #bbb;
 padding:6px 8px;font:12px sans-serif;max-height:90vh;overflow:auto">
 <b>live</b> <span id="liveclock">connecting…</span>
 <table id="livetable"><thead><tr><th>vehicle</th><th>state</th><th>mode</th><th>pred. err s</th><th>cmd EAS</th>
 <th></th></tr></thead><tbody></tbody></table>
 <div id="liveclosest"></div>
 <div>token <input id="livetoken" size="12"> <button id="livertlall">RTL all</button></div>
 <div id="liveresult"></div>
</div>
<script>
(function () {
  const D = JSON.parse(document.getElementById("data").textContent);
  const V = D.view, NS = "http://www.w3.org/2000/svg";
  const px = (lon) => (lon - V.lon0) * V.coslat, py = (lat) => -(lat - V.lat0);
  const svg = document.getElementById("map");
  const vb = svg.getAttribute("viewBox").split(" ").map(Number);
  const r = Math.max(vb[2], vb[3]) / 110;
  const layer = document.createElementNS(NS, "g");
  layer.setAttribute("id", "live");
  svg.appendChild(layer);
  const tokenBox = document.getElementById("livetoken");
  const m = /token=([^&]+)/.exec(location.hash);
  if (m) tokenBox.value = decodeURIComponent(m[1]);
  const live = window.gcsLive = {updates: 0, last: null, markers: {}};
  live.control = function (action, vehicle, token) {
    return fetch("/control", {method: "POST", headers: {"Content-Type": "application/json",
      "X-Token": token === undefined ? tokenBox.value : token}, body: JSON.stringify({action, vehicle})})
      .then(res => res.json().then(j => { j.status = res.status;
        document.getElementById("liveresult").textContent = (j.ok ? "sent: " : "refused: ") +
          (j.ok ? j.action + " " + j.vehicles.join(", ") : j.error); return j; }));
  };
  document.getElementById("livertlall").onclick = () => live.control("rtl", "all");
  const fmt = (v, n) => (v === null || v === undefined) ? "–" : Number(v).toFixed(n);
  function update(s) {
    live.updates += 1; live.last = s;
    document.getElementById("liveclock").textContent = s.mission_time_s === null ? "clock not started"
      : "mission clock " + s.mission_time_s.toFixed(1) + " s";
    const body = document.querySelector("#livetable tbody");
    for (const [vid, v] of Object.entries(s.vehicles)) {
      let row = document.getElementById("live-row-" + vid);
      if (!row) {
        row = document.createElement("tr"); row.id = "live-row-" + vid;
        row.innerHTML = "<td></td><td></td><td></td><td></td><td></td>" +
          "<td><button>RTL</button><button>hand back</button></td>";
        const b = row.querySelectorAll("button");
        b[0].onclick = () => live.control("rtl", vid); b[1].onclick = () => live.control("hand_back", vid);
        body.appendChild(row);
      }
      const c = row.children;
      c[0].textContent = vid; c[1].textContent = v.status; c[2].textContent = v.mode || "–";
      c[3].textContent = v.arrival_error_s !== null ? fmt(v.arrival_error_s, 2) + " (arrived)"
        : fmt(v.predicted_error_s, 2);
      c[4].textContent = fmt(v.cmd_eas_mps, 2);
      if (v.lon === undefined) continue;
      let mk = live.markers[vid];
      if (!mk) {
        mk = live.markers[vid] = document.createElementNS(NS, "circle");
        mk.setAttribute("id", "live-" + vid); mk.setAttribute("r", r);
        mk.setAttribute("fill", "#d62728"); mk.setAttribute("stroke", "#fff");
        mk.setAttribute("vector-effect", "non-scaling-stroke");
        layer.appendChild(mk);
      }
      mk.setAttribute("cx", px(v.lon)); mk.setAttribute("cy", py(v.lat));
      mk.dataset.x = v.x; mk.dataset.y = v.y;
    }
    document.getElementById("liveclosest").textContent = s.closest_pair
      ? "closest predicted: " + s.closest_pair.join("–") + " " + fmt(s.closest_predicted_m, 0) + " m" : "";
  }
  const es = new EventSource("/events");
  es.onmessage = (e) => update(JSON.parse(e.data));
})();
</script>
"""


def inject_live(page_html: str) -> str:
    """The mission page with the live layer; its content policy opened to its own server (events, controls)."""
    page_html = page_html.replace("default-src 'none';", "default-src 'none'; connect-src 'self';", 1)
    i = page_html.rfind("</body>")
    return page_html[:i] + LIVE_LAYER + page_html[i:] if i >= 0 else page_html + LIVE_LAYER
