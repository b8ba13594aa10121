"""`proctor dashboard`: the live web page of a running deployment, with a browser teleop station.

    proctor dashboard [--listen HOST:PORT] [--router EP] [--prefix P] [--insecure]
                      [--login-user U --login-password-file F] [--tls-cert C --tls-key K] [--frame-rate R]

A Zenoh client (its own user, `dashboard`, in common/security.py) that subscribes to the
evaluator's metrics, the supervisor's leases and interventions, the learner's stats and every
actor's state, and to an actor's camera frames only while a page shows them (the actor renders
frames only while someone subscribes). A web server (aiohttp, services/dashboard/web.py) serves the
page (services/dashboard/page.py) and pushes updates over a WebSocket: each evaluation at once,
actors/leases/budget/learner at most 5 times per second, frames at most `--frame-rate` per second
per actor. A page can take over an actor with its keyboard or gamepad: the server runs a station for
it (services/dashboard/stations.py), the same station as `proctor attach`.

The page needs a login (user `researcher`, the password in `dashboard-web.password` of the
deployment's secrets, from `proctor secure init` or `proctor up`), except with `--insecure`, which
is for local experiments and listens on loopback only. With `--tls-cert`/`--tls-key` it serves
HTTPS (`proctor up --tls` makes a certificate signed by the run's CA). Environment:
PROCTOR_DASHBOARD (listen), PROCTOR_DASHBOARD_INSECURE, PROCTOR_DASHBOARD_PASSWORD_FILE,
PROCTOR_DASHBOARD_TLS_CERT, PROCTOR_DASHBOARD_TLS_KEY, and the services' PROCTOR_ROUTER,
PROCTOR_PREFIX, PROCTOR_ZENOH_*.
"""
from __future__ import annotations

import argparse
import asyncio
import base64
import io
import ipaddress
import json
import logging
import os
import queue
import ssl
import sys
import threading
import time
from dataclasses import asdict, dataclass

from common.protocol import Keys, ProtocolError, decode
from common.security import DASHBOARD_WEB_USER
from common.transport import TransportConfig, open_session, stop_on_signals
from services.dashboard.auth import WebLogin
from services.dashboard.core import DashboardCore
from services.dashboard.stations import BrowserStation

log = logging.getLogger("proctor.dashboard")

#: the pump's longest sleep (s) when nothing wakes it
PUMP_PERIOD_S = 0.1
STATE_PERIOD_S = 0.2
#: the messages queued as they come (states and frames keep only the latest per actor)
QUEUED = ("metrics", "leases", "learner_stats", "intervention")


@dataclass
class DashboardConfig:
    """What `proctor dashboard` serves and how."""

    listen: str = "127.0.0.1:8080"
    """HOST:PORT of the web server (PORT 0: any free port)"""
    insecure: bool = False
    """no login (local experiments only: loopback addresses only)"""
    login_user: str = DASHBOARD_WEB_USER
    """the page's login user"""
    login_password_file: str | None = None
    """file holding the page's login password (dashboard-web.password of the deployment's secrets)"""
    tls_cert: str | None = None
    """certificate (PEM) for HTTPS"""
    tls_key: str | None = None
    """its private key (PEM)"""
    frame_rate: float = 5.0
    """camera frames per second per actor sent to the pages, at most"""
    station_wait: float = 10.0
    """seconds a browser station waits for its actor's first state and for a supervisor"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    env = os.environ.get
    parser.add_argument("--listen", default=env("PROCTOR_DASHBOARD") or DashboardConfig.listen,
                        help="HOST:PORT to serve on (env PROCTOR_DASHBOARD; 127.0.0.1:8080)")
    parser.add_argument("--router", default=None, help="Zenoh router endpoint (env PROCTOR_ROUTER)")
    parser.add_argument("--prefix", default=None, help="key prefix (env PROCTOR_PREFIX)")
    parser.add_argument("--insecure", action="store_true", default=env("PROCTOR_DASHBOARD_INSECURE", "") not in ("", "0"),
                        help="no login (loopback only; env PROCTOR_DASHBOARD_INSECURE=1)")
    parser.add_argument("--login-user", default=DashboardConfig.login_user, help="the page's login user (researcher)")
    parser.add_argument("--login-password-file", default=env("PROCTOR_DASHBOARD_PASSWORD_FILE"),
                        help="the login password's file (env PROCTOR_DASHBOARD_PASSWORD_FILE)")
    parser.add_argument("--tls-cert", default=env("PROCTOR_DASHBOARD_TLS_CERT"), help="HTTPS certificate (PEM)")
    parser.add_argument("--tls-key", default=env("PROCTOR_DASHBOARD_TLS_KEY"), help="HTTPS private key (PEM)")
    parser.add_argument("--frame-rate", type=float, default=DashboardConfig.frame_rate,
                        help="camera frames per second per actor sent to pages, at most (5)")


def parse_listen(listen: str) -> tuple[str, int]:
    """HOST:PORT -> (host, port); ValueError with the reason."""
    host, sep, port = listen.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"--listen must be HOST:PORT, got {listen!r}")
    return host.strip("[]"), int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def config_from_args(args) -> DashboardConfig:
    """The DashboardConfig of parsed flags; SystemExit with the reason if they are bad."""
    cfg = DashboardConfig(listen=args.listen, insecure=args.insecure, login_user=args.login_user,
                          login_password_file=args.login_password_file, tls_cert=args.tls_cert,
                          tls_key=args.tls_key, frame_rate=args.frame_rate)
    try:
        host, _ = parse_listen(cfg.listen)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    if cfg.insecure and not is_loopback(host):
        raise SystemExit(f"--insecure serves the page without a login: listen on a loopback address, not {host}")
    if not cfg.insecure and not cfg.login_password_file:
        raise SystemExit("the dashboard needs a login password: --login-password-file (dashboard-web.password of "
                         "`proctor secure init` / `proctor up`), or --insecure for a local experiment")
    if bool(cfg.tls_cert) != bool(cfg.tls_key):
        raise SystemExit("HTTPS needs both --tls-cert and --tls-key")
    if not cfg.frame_rate > 0:
        raise SystemExit(f"--frame-rate must be > 0, got {cfg.frame_rate}")
    return cfg


def encode_jpeg(image) -> str:
    """An H x W x 3 uint8 image as base64 JPEG."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=85)
    return base64.b64encode(buf.getvalue()).decode()


class DashboardService:
    """The Zenoh shell and web server of the dashboard (module docstring); `run()` -> exit code."""

    def __init__(self, cfg: DashboardConfig, tc: TransportConfig, login: WebLogin | None = None):
        self.cfg, self.tc, self.keys = cfg, tc, Keys(tc.prefix)
        self.login = login or (WebLogin.insecure() if cfg.insecure
                               else WebLogin.from_file(cfg.login_user, cfg.login_password_file))
        self.core = DashboardCore()
        self.url: str | None = None
        """the page's address once serving"""
        self.ready = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._states: dict[str, bytes] = {}
        self._frames: dict[str, bytes] = {}
        self._frame_subs: dict = {}
        self._frame_sent_at: dict[str, float] = {}
        self._stations: list[BrowserStation] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._session = None
        self.web = None

    def stop(self) -> None:
        self._stop.set()
        self._wakeup()

    # ------------------------------------------------------------------ called by the web side

    def core_snapshot(self, history: bool = True) -> dict:
        with self._lock:
            return self.core.snapshot(time.time(), history)

    def want_frames(self, actors: set[str]) -> None:
        """Subscribe to exactly these actors' frames (the actor renders only while someone does)."""
        if self._session is None:
            return
        for actor in [a for a in self._frame_subs if a not in actors]:
            self._frame_subs.pop(actor).undeclare()
            self._frames.pop(actor, None)
        for actor in sorted(actors - set(self._frame_subs)):
            self._frame_subs[actor] = self._session.declare_subscriber(
                self.keys.frame(actor), lambda sample, a=actor: self._on_frame(a, sample))

    def start_station(self, station_id: str, actor: str) -> BrowserStation:
        station = BrowserStation(station_id, actor, self.tc, wait=self.cfg.station_wait).start()
        self._stations = [s for s in self._stations if s.running] + [station]
        return station

    # ------------------------------------------------------------------ Zenoh callbacks (copy only)

    def _wakeup(self) -> None:
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None:
            try:
                loop.call_soon_threadsafe(wake.set)
            except RuntimeError:  # the loop is closed
                pass

    def _queued(self, kind: str):
        def on_sample(sample) -> None:
            self._inbox.put((kind, sample.payload.to_bytes()))
            self._wakeup()
        return on_sample

    def _on_state(self, sample) -> None:
        self._states[str(sample.key_expr)] = sample.payload.to_bytes()

    def _on_frame(self, actor: str, sample) -> None:
        self._frames[actor] = sample.payload.to_bytes()

    # ------------------------------------------------------------------ the pump

    def _decode(self, kind: str, payload: bytes) -> dict | None:
        try:
            return decode(kind, payload)
        except ProtocolError as exc:
            self.core.rejects.reject(f"malformed_{kind}", str(exc))
            return None

    def _take_messages(self, now: float) -> tuple[list[dict], bool]:
        """Apply what arrived to the core; (messages to send at once, whether the state changed)."""
        handlers = {"metrics": self.core.on_metrics, "leases": self.core.on_leases,
                    "learner_stats": self.core.on_learner_stats, "intervention": self.core.on_intervention}
        now_msgs, changed = [], False
        with self._lock:
            while True:
                try:
                    kind, payload = self._inbox.get_nowait()
                except queue.Empty:
                    break
                msg = self._decode(kind, payload)
                if msg is not None:
                    event = handlers[kind](msg, now)
                    changed = True
                    if event and event["type"] == "metrics":
                        now_msgs.append(event)
            for key in list(self._states):
                msg = self._decode("state", self._states.pop(key))
                if msg is not None:
                    self.core.on_state(msg, now)
                    changed = True
        return now_msgs, changed

    async def _send_frames(self, now: float) -> None:
        for actor in list(self._frames):
            if now - self._frame_sent_at.get(actor, 0.0) < 1.0 / self.cfg.frame_rate:
                continue
            payload = self._frames.pop(actor, None)
            msg = self._decode("frame", payload) if payload is not None else None
            if msg is None:
                continue
            with self._lock:
                self.core.counts["frame"] += 1
            self._frame_sent_at[actor] = now
            await self.web.send_frame(actor, {"type": "frame", "actor": actor, "seq": msg["seq"], "sent": msg["sent"],
                                              "jpeg": encode_jpeg(msg["image"])})

    async def _pump(self) -> None:
        last_state, dirty = 0.0, True
        while not self._stop.is_set():
            try:
                await asyncio.wait_for(self._wake.wait(), PUMP_PERIOD_S)
            except asyncio.TimeoutError:
                pass
            self._wake.clear()
            now = time.time()
            messages, changed = self._take_messages(now)
            dirty = dirty or changed
            for message in messages:
                await self.web.broadcast(message)
            if now - last_state >= STATE_PERIOD_S:
                await self.web.broadcast({"type": "state", "state": self.core_snapshot(history=False)})
                last_state, dirty = now, False
            await self._send_frames(now)

    # ------------------------------------------------------------------ run

    def run(self) -> int:
        try:
            return asyncio.run(self._main())
        except OSError as exc:  # e.g. the port is taken
            print(f"[dashboard] cannot serve on {self.cfg.listen}: {exc}", file=sys.stderr)
            return 1

    def _ssl_context(self) -> ssl.SSLContext | None:
        if not self.cfg.tls_cert:
            return None
        ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        ctx.load_cert_chain(self.cfg.tls_cert, self.cfg.tls_key)
        return ctx

    async def _main(self) -> int:
        from aiohttp import web

        from services.dashboard.web import DashboardWeb

        self._loop, self._wake = asyncio.get_running_loop(), asyncio.Event()
        try:
            session = await asyncio.to_thread(open_session, self.tc)
        except Exception as exc:
            print(f"[dashboard] {exc}", file=sys.stderr)
            return 1
        k = self.keys
        with session:
            self._session = session
            subs = [session.declare_subscriber(k.metrics, self._queued("metrics")),
                    session.declare_subscriber(k.leases, self._queued("leases")),
                    session.declare_subscriber(k.learner_stats, self._queued("learner_stats")),
                    session.declare_subscriber(k.interventions, self._queued("intervention")),
                    session.declare_subscriber(k.state("*"), self._on_state)]
            token = session.liveliness().declare_token(k.alive("dashboard", f"{os.uname().nodename}-{os.getpid()}"))
            ssl_context = self._ssl_context()
            self.web = DashboardWeb(self, self.login, secure_cookie=ssl_context is not None)
            runner = web.AppRunner(self.web.app, access_log=None)
            await runner.setup()
            host, port = parse_listen(self.cfg.listen)
            site = web.TCPSite(runner, host, port, ssl_context=ssl_context)
            try:
                await site.start()
                bound = runner.addresses[0][1] if runner.addresses else port
                shown = f"[{host}]" if ":" in host else host
                self.url = f"{'https' if ssl_context else 'http'}://{shown}:{bound}/"
                login = ("no login (--insecure)" if not self.login.required
                         else f"login {self.login.user}, password in {self.cfg.login_password_file}")
                print(f"[dashboard] serving {self.url} ({login}); router {self.tc.router}", flush=True)
                self.ready.set()
                await self._pump()
            finally:
                await self.web.close_pages()
                for station in self._stations:
                    station.stop()
                for station in self._stations:
                    await asyncio.to_thread(station.join, 5.0)
                await runner.cleanup()
                for sub in [*subs, *self._frame_subs.values()]:
                    sub.undeclare()
                self._frame_subs.clear()
                token.undeclare()
                self._session = None
        stats = {"counts": self.core.counts, "rejects": self.core.rejects.snapshot(),
                 "web_rejects": self.web.rejects.snapshot(), "logins": self.login.logins,
                 "failed_logins": self.login.failures}
        print("[dashboard] done " + json.dumps(stats), flush=True)
        return 0


def run(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = config_from_args(args)
    tc = TransportConfig.from_env(router=args.router, prefix=args.prefix)
    try:
        service = DashboardService(cfg, tc)
    except ValueError as exc:
        print(f"[dashboard] {exc}", file=sys.stderr)
        return 1
    print("[dashboard] config " + json.dumps({**asdict(cfg), "router": tc.router, "prefix": tc.prefix,
                                              "zenoh_user": tc.user}), flush=True)
    with stop_on_signals(service.stop):
        return service.run()
