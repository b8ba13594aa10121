"""The dashboard's web server (aiohttp): routes, login, the WebSocket of each page.

| route | what |
|---|---|
| `GET /` | the page (services/dashboard/page.py); without a session: redirect to `/login` |
| `GET /login`, `POST /login` | the login form; a good login sets the session cookie and redirects to `/` |
| `POST /logout` | ends the session |
| `GET /api/state` | the state as JSON (`DashboardCore.snapshot`); 401 without a session cookie or HTTP Basic login |
| `GET /ws` | the page's WebSocket (401 without a session; a foreign `Origin` is refused with 403) |

With `--insecure` nothing asks for a login. Bad page messages (not JSON, unknown type, malformed
input) are answered with an `error` message, counted (`rejects`) and logged; the connection stays.
"""
from __future__ import annotations

import asyncio
import json
import logging
import time
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from common.transport import RejectCounter
from services.dashboard.auth import COOKIE, WebLogin
from services.dashboard.page import dashboard_page, login_page

log = logging.getLogger("proctor.dashboard.web")

#: seconds between a page's state updates and teleop status messages
STATE_PERIOD_S, TELEOP_PERIOD_S = 0.2, 0.2
MAX_MESSAGE = 64 * 1024


class PageConnection:
    """One open page: its WebSocket, the cameras it shows, its browser station (if driving)."""

    def __init__(self, ws: web.WebSocketResponse, user: str, number: int):
        self.ws, self.user, self.number = ws, user, number
        self.cameras: set[str] = set()
        self.station = None  # services.dashboard.stations.BrowserStation
        self.drives = 0

    async def send(self, message: dict) -> None:
        if not self.ws.closed:
            try:
                await self.ws.send_str(json.dumps(message))
            except (ConnectionError, RuntimeError) as exc:  # closing underneath us
                log.debug("page %d: send failed: %s", self.number, exc)


def _user(request: web.Request, login: WebLogin) -> str | None:
    """The request's user: a valid session cookie or HTTP Basic login (always someone when insecure)."""
    return (login.session_user(request.cookies.get(COOKIE), time.time())
            or login.basic_user(request.headers.get("Authorization")))


def _same_origin(request: web.Request) -> bool:
    """A WebSocket from a page of this server (browsers send Origin; other clients may omit it)."""
    origin = request.headers.get("Origin")
    return origin is None or urlsplit(origin).netloc == request.host


class DashboardWeb:
    """The aiohttp application around a dashboard service (`services.dashboard.main.DashboardService`:
    its `core_snapshot`, `want_frames`, `start_station`)."""

    def __init__(self, service, login: WebLogin, secure_cookie: bool = False):
        self.service, self.login, self.secure_cookie = service, login, secure_cookie
        self.pages: set[PageConnection] = set()
        self.rejects = RejectCounter("dashboard.web")
        self._pages_opened = 0
        self.app = web.Application(client_max_size=MAX_MESSAGE)
        self.app.add_routes([web.get("/", self.index), web.get("/login", self.login_form),
                             web.post("/login", self.login_submit), web.post("/logout", self.logout),
                             web.get("/api/state", self.api_state), web.get("/ws", self.websocket)])

    # ------------------------------------------------------------------ pages

    async def index(self, request: web.Request) -> web.StreamResponse:
        user = _user(request, self.login)
        if user is None:
            raise web.HTTPFound("/login")
        return web.Response(text=dashboard_page(user, self.login.required), content_type="text/html")

    async def login_form(self, request: web.Request) -> web.StreamResponse:
        if not self.login.required:
            raise web.HTTPFound("/")
        return web.Response(text=login_page(), content_type="text/html")

    async def login_submit(self, request: web.Request) -> web.StreamResponse:
        if not self.login.required:
            raise web.HTTPFound("/")
        form = await request.post()
        user, password = str(form.get("user", "")), str(form.get("password", ""))
        if not self.login.check(user, password):
            await asyncio.sleep(0.5)  # slows guessing down
            return web.Response(text=login_page("wrong user or password", user), content_type="text/html",
                                status=401)
        response = web.HTTPFound("/")
        response.set_cookie(COOKIE, self.login.start_session(user, time.time()), httponly=True, samesite="Strict",
                            secure=self.secure_cookie, max_age=int(self.login.session_ttl_s))
        raise response

    async def logout(self, request: web.Request) -> web.StreamResponse:
        self.login.end_session(request.cookies.get(COOKIE))
        response = web.HTTPFound("/login")
        response.del_cookie(COOKIE)
        raise response

    async def api_state(self, request: web.Request) -> web.StreamResponse:
        if _user(request, self.login) is None:
            return web.json_response({"error": "login required: POST /login or HTTP Basic"}, status=401,
                                     headers={"WWW-Authenticate": 'Basic realm="proctor dashboard"'})
        history = request.query.get("history", "1") not in ("0", "false", "no")
        return web.json_response(self.service.core_snapshot(history=history))

    # ------------------------------------------------------------------ the WebSocket

    async def websocket(self, request: web.Request) -> web.StreamResponse:
        user = _user(request, self.login)
        if user is None:
            return web.json_response({"error": "login required"}, status=401)
        if not _same_origin(request):
            self.rejects.reject("foreign_origin", request.headers.get("Origin", ""))
            return web.json_response({"error": "foreign origin"}, status=403)
        ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=MAX_MESSAGE)
        await ws.prepare(request)
        self._pages_opened += 1
        page = PageConnection(ws, user, self._pages_opened)
        self.pages.add(page)
        log.info("page %d opened by %s", page.number, user)
        await page.send({"type": "snapshot", "state": self.service.core_snapshot(history=True)})
        teleop = asyncio.ensure_future(self._teleop_updates(page))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    await self.on_page_message(page, msg.data)
                elif msg.type == WSMsgType.ERROR:
                    log.info("page %d: connection error %s", page.number, ws.exception())
        finally:
            teleop.cancel()
            self.pages.discard(page)
            self._end_driving(page, closed=True)
            self.service.want_frames(self.cameras_wanted())
            log.info("page %d closed", page.number)
        return ws

    async def on_page_message(self, page: PageConnection, text: str) -> None:
        """One message of a page; a bad one is answered with `error`, counted and logged."""
        try:
            msg = json.loads(text)
            if not isinstance(msg, dict):
                raise ValueError("a message must be a JSON object")
            kind = msg.get("type")
            if kind == "input":
                if page.station is None:
                    return  # not driving (a late input after "stop driving")
                page.station.input.update(msg.get("keys", []), msg.get("gamepad"))
            elif kind == "frames":
                actors = msg.get("actors", [])
                if not isinstance(actors, list) or not all(isinstance(a, str) and a for a in actors):
                    raise ValueError("frames: actors must be a list of actor ids")
                page.cameras = set(actors[:32])
                self.service.want_frames(self.cameras_wanted())
            elif kind == "drive":
                actor = msg.get("actor")
                if actor is not None and (not isinstance(actor, str) or not actor or "/" in actor or "*" in actor):
                    raise ValueError("drive: actor must be an actor id or null")
                self._drive(page, actor)
            else:
                raise ValueError(f"unknown message type {kind!r}")
        except (ValueError, TypeError) as exc:  # json.JSONDecodeError is a ValueError
            self.rejects.reject("bad_page_message", str(exc))
            await page.send({"type": "error", "error": str(exc)[:200]})

    def cameras_wanted(self) -> set[str]:
        return set().union(*(p.cameras for p in self.pages)) if self.pages else set()

    def _drive(self, page: PageConnection, actor: str | None) -> None:
        if page.station is not None and page.station.actor_id == actor and page.station.running:
            return
        self._end_driving(page, closed=False)
        if actor is not None:
            page.drives += 1
            station_id = f"web-{page.user}-{page.number}-{page.drives}".replace("/", "_").replace("*", "_")
            page.station = self.service.start_station(station_id, actor)

    @staticmethod
    def _end_driving(page: PageConnection, closed: bool) -> None:
        if page.station is None:
            return
        if closed:
            page.station.close()  # the actor holds first, then the lease is released
        else:
            page.station.stop()
        page.station = None

    async def _teleop_updates(self, page: PageConnection) -> None:
        last = None
        while not page.ws.closed:
            status = page.station.status() if page.station is not None else {"actor": None}
            if status != last:
                await page.send({"type": "teleop", "teleop": status})
                last = status
            await asyncio.sleep(TELEOP_PERIOD_S)

    # ------------------------------------------------------------------ broadcasts (the service's pump)

    async def broadcast(self, message: dict) -> None:
        if self.pages:
            await asyncio.gather(*(p.send(message) for p in list(self.pages)))

    async def send_frame(self, actor: str, message: dict) -> None:
        pages = [p for p in self.pages if actor in p.cameras]
        if pages:
            await asyncio.gather(*(p.send(message) for p in pages))

    async def close_pages(self) -> None:
        for page in list(self.pages):
            self._end_driving(page, closed=False)
            await page.ws.close()
