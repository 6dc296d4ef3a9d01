"""The console's server: the page, ``GET /api/state`` and the ``/ws`` websocket (Starlette on
uvicorn), in front of a ConsoleSession (``runtime.py``), with the refusals a server that
moves a robot needs.

Security (issue 13, item 5):

- **Bind**: loopback unless ``allow_remote`` (:func:`check_bind`; another address prints a
  warning). The ``Host`` header must name the bound host (Starlette's
  ``TrustedHostMiddleware``), which stops DNS-rebinding pages.
- **Token** on ``/``, ``/api/state`` and ``/ws``: the query's ``token=``, the cookie that
  ``GET /?token=...`` sets (HttpOnly, SameSite=Strict, named per port: cookies are not
  isolated by port), or ``Authorization: Bearer``; compared in constant time. Wrong or
  missing: HTTP 403, and on ``/ws`` close code 4401. ``/static/`` is public (package files).
- **Origin** of ``/ws``: the page's own origin (``http://<host>:<port>``, also ``localhost``
  for ``127.0.0.1`` and the reverse); another origin is closed with 4403, so that another
  web page the user visits cannot drive the slave, even with the cookie. A connection without
  ``Origin`` is not a browser's (a script that holds the token) and is let in.
- **One operator**: a second ``role=operator`` gets 4409 while the first is connected;
  watchers (``role=watch``, the default) are read-only, their control messages dropped and
  counted; beyond ``max_watchers`` watchers a new one gets 4429.

A refused websocket is accepted and at once closed with the code above, before any message
is sent and before the session hears of it: a browser reports a handshake refused with an
HTTP status only as close code 1006, so the page could not say why.

Broadcast: one task calls ``session.state()`` and serialises it once per tick
(:data:`STATE_HZ`); every client has its own sender task and a one-frame slot, so a slow
client only loses frames (counted), never delays the others, the loop or the receive path.
Replies, errors and pongs have a bounded queue of their own. Frames are at most
:data:`~teleprim.interfaces.console.protocol.MAX_MESSAGE_BYTES` for the protocol (counted and
dropped beyond), and uvicorn closes a connection whose frame exceeds :data:`WS_MAX_SIZE`.

State sinks: each tick's state also goes to the app's ``sinks`` (:class:`StateSink`), clients
or not: :class:`FoxgloveState` logs it on Foxglove's WebSocket protocol (``teleprim console
--foxglove``). They see the state the server has at its tick (60-90 Hz), not every cycle
of the 1 kHz loop, which runs in another process.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import math
import secrets
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import uvicorn
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import HTTPConnection, Request
from starlette.responses import FileResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from teleprim.errors import ArgumentError, TeleprimError
from teleprim.interfaces.console.protocol import (
    OPERATOR,
    PROTOCOL_VERSION,
    WATCHER,
    DropCounter,
    Dropped,
    Handlers,
)
from teleprim.interfaces.console.protocol import Protocol as MessageProtocol
from teleprim.interfaces.live import real_time_priority

log = logging.getLogger("teleprim.console")

#: State frames a second to every client. The issue asks >= 60 at the page; on a loaded
#: machine the broadcast task wakes late and a tick more than a period late is skipped, so
#: the margin covers that (bench/console.py: 51 of 75 made at a load average of 10).
STATE_HZ = 90.0
#: Watchers at once (each costs a send per state frame).
MAX_WATCHERS = 32
#: Replies (and errors, pongs) queued for one client before further ones are dropped.
MAX_REPLIES = 32
#: uvicorn closes a connection whose frame is larger (code 1009); the protocol's own limit
#: (4 KiB, counted) is below it.
WS_MAX_SIZE = 64 * 1024
#: The kernel's send buffer of each connection, bytes (Linux doubles it): state frames of a
#: few kB at 90 Hz need far less; more only lengthens a slow client's lag.
SEND_BUFFER = 32 * 1024
#: The console's default port.
DEFAULT_PORT = 8765
#: SCHED_FIFO priority of the server's event-loop thread where the OS allows it (None: the
#: normal policy), one below the loop's (``runtime.LOOP_PRIORITY``): a command goes from its
#: socket to the loop through this thread, which must not queue behind the machine's other
#: work; the threads and processes it starts run under the normal policy (a learn job).
SERVER_PRIORITY: int | None = 9
#: The page, its scripts and styles (the page engineer's files).
STATIC_DIR = Path(__file__).with_name("static")
#: Names of the loopback host.
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
#: Close codes of refused websockets.
CLOSE_TOKEN, CLOSE_ORIGIN, CLOSE_ROLE, CLOSE_BUSY, CLOSE_FULL = 4401, 4403, 4400, 4409, 4429
#: Headers of the page: no Referer (the URL holds the token), not framed by another page.
PAGE_HEADERS = {"Cache-Control": "no-store", "Referrer-Policy": "no-referrer", "X-Frame-Options": "DENY",
                "Content-Security-Policy": "frame-ancestors 'none'", "X-Content-Type-Options": "nosniff"}


class Session(Protocol):
    """What the server calls of a ConsoleSession (console_protocol.md)."""

    names: tuple[str, ...]

    def operator_command(self, velocity: Sequence[float], stamp: dict | None = None) -> bool: ...
    def operator_lost(self) -> None: ...
    def handle(self, message: dict) -> dict: ...
    def state(self) -> dict: ...
    def scene(self) -> dict: ...


class StateSink(Protocol):
    """Something that takes every tick's state (``session.state()``'s dict)."""

    def log_state(self, state: Mapping[str, Any]) -> None: ...


class FoxgloveState:
    """The session's state, every tick, as the channels of
    :class:`~teleprim.interfaces.foxglove.FoxgloveLive` (the peg's pose, clock, force and
    velocities; the scene on subscription).

    Parameters
    ----------
    live : FoxgloveLive
        Built for the session's DOF names (its order of every vector).
    names : sequence of str
        The session's DOF names, the keys of the state's per-axis objects.
    """

    def __init__(self, live: Any, names: Sequence[str]) -> None:
        self.live = live
        self.names = tuple(names)
        self._t = -math.inf  # the last state's time: a tick that found no newer snapshot logs nothing

    def _vector(self, by_name: Mapping[str, float]) -> list[float]:
        return [float(by_name[n]) for n in self.names]

    def log_state(self, state: Mapping[str, Any]) -> None:
        t = float(state["t"])
        if not t > self._t:
            return
        self._t = t
        s = state["clock"]["s"]
        self.live.log(t, self._vector(state["position"]), math.nan if s is None else float(s),
                      float(state["force"]), self._vector(state["v_operator"]), self._vector(state["v_agent"]),
                      self._vector(state["velocity"]), bool(state["autonomous"]))


def new_token() -> str:
    """A random token for the URL (32 bytes, URL-safe base64), as Jupyter prints one."""
    return secrets.token_urlsafe(32)


def is_loopback(host: str) -> bool:
    """``host`` is a loopback name or address (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind(host: str, allow_remote: bool) -> str | None:
    """Refuse a non-loopback ``host`` unless ``allow_remote``; the warning to print then.

    Raises
    ------
    ArgumentError
        ``host`` is not loopback and ``allow_remote`` is false.
    """
    if is_loopback(host):
        return None
    if not allow_remote:
        raise ArgumentError(f"host {host} is not loopback: a console there lets other machines drive the "
                            "slave; give allow_remote to bind it anyway", parameter="host")
    return (f"warning: the console listens on {host}: anyone who can reach it and has the token can drive "
            "the slave")


def _is_wildcard(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_unspecified
    except ValueError:
        return False


def _netloc(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def page_origins(host: str, port: int) -> frozenset[str] | None:
    """The origins the page is served from; None for a wildcard bind (then: the request's host)."""
    if _is_wildcard(host):
        return None
    hosts = LOOPBACK_NAMES if is_loopback(host) else (host,)
    return frozenset(f"http://{_netloc(h, port)}" for h in hosts)


def _allowed_hosts(host: str) -> list[str]:
    if _is_wildcard(host):
        return ["*"]
    return list(LOOPBACK_NAMES) if is_loopback(host) else [host.strip("[]")]


class Client:
    """One websocket client: its role, its latest state frame, its queued replies.

    The broadcaster :meth:`offer_state` s every tick; a frame not yet sent is replaced (and
    counted in ``frames_dropped``), so a client that reads slowly holds at most one frame.
    """

    def __init__(self, websocket: WebSocket, role: str) -> None:
        self.websocket = websocket
        self.role = role
        self._state: str | None = None
        self._replies: deque[str] = deque()
        self._ready = asyncio.Event()
        self.frames_sent = 0
        self.frames_dropped = 0
        self.replies_dropped = 0

    def offer_state(self, text: str) -> None:
        """The newest state frame (shared text); replaces one not yet sent."""
        if self._state is not None:
            self.frames_dropped += 1
        self._state = text
        self._ready.set()

    def offer(self, message: Mapping[str, Any]) -> None:
        """Queue a reply, error or pong (dropped if :data:`MAX_REPLIES` are waiting)."""
        if len(self._replies) >= MAX_REPLIES:
            self.replies_dropped += 1
            return
        self._replies.append(_dumps(message))
        self._ready.set()

    async def run(self) -> None:
        """Send what is offered until the connection closes."""
        try:
            while True:
                await self._ready.wait()
                self._ready.clear()
                while self._replies:
                    await self.websocket.send_text(self._replies.popleft())
                if self._state is not None:
                    text, self._state = self._state, None
                    await self.websocket.send_text(text)
                    self.frames_sent += 1
        except Exception:
            # The connection is gone (WebSocketDisconnect, uvicorn's ClientDisconnected, an
            # OSError): the receive side sees it too and cleans up; never kill the server.
            return


def _dumps(obj: Mapping[str, Any]) -> str:
    """JSON text of a message; non-finite numbers (a session bug) become null, never NaN."""
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":"))
    except (ValueError, TypeError):
        from teleprim.io import json_ready

        return json.dumps(json_ready(obj), allow_nan=False, separators=(",", ":"), default=str)


class ConsoleApp:
    """The server's state and endpoints for one session (:func:`create_app` builds its app).

    Parameters
    ----------
    session : Session
        The ConsoleSession (started by the caller).
    token : str
        The secret every endpoint but ``/static/`` needs.
    host, port : str, int
        Where the server is reached: the page's origin and the allowed ``Host``.
    state_hz : float
        State frames a second to every client.
    max_watchers : int
        Watchers at once.
    static_dir : Path
        The page's files (``index.html`` and its assets).
    sinks : sequence of StateSink
        Also given every tick's state, with or without clients (a failing one is logged and
        counted in ``sink_errors``, the broadcast goes on).
    """

    def __init__(self, session: Session, token: str, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 state_hz: float = STATE_HZ, max_watchers: int = MAX_WATCHERS,
                 static_dir: Path = STATIC_DIR, sinks: Sequence[StateSink] = ()) -> None:
        if not isinstance(token, str) or len(token) < 8:
            raise ArgumentError("token must be a string of at least 8 characters", parameter="token")
        if not 1.0 <= state_hz <= 1000.0:
            raise ArgumentError(f"state_hz must be in [1, 1000], got {state_hz}", parameter="state_hz")
        self.session = session
        self.token = token
        self.host, self.port = host, port
        self.origins = page_origins(host, port)
        self.cookie = f"teleprim_token_{port}"
        self.period = 1.0 / state_hz
        self.max_watchers = max_watchers
        self.static_dir = Path(static_dir)
        self.protocol = MessageProtocol(session.names)
        self.drops = DropCounter()
        self.clients: set[Client] = set()
        self.operator: Client | None = None
        self.ticks = 0
        self.scheduling: str | None = None  # the serving thread's policy, once it serves
        self.state_errors = 0
        self.sinks = tuple(sinks)
        self.sink_errors = 0
        self._control_lock = asyncio.Lock()
        self.handlers = Handlers({"command": self._command, "ping": self._ping}, default=self._control)

    # --- security ---------------------------------------------------------------------------
    def authorised(self, conn: HTTPConnection) -> bool:
        """A valid token in the query, the cookie or an ``Authorization: Bearer`` header."""
        offered = [conn.query_params.get("token"), conn.cookies.get(self.cookie)]
        scheme, _, credential = conn.headers.get("authorization", "").partition(" ")
        if scheme.lower() == "bearer":
            offered.append(credential.strip())
        expected = self.token.encode()
        return any(secrets.compare_digest(t.encode(), expected) for t in offered if t)

    def origin_allowed(self, conn: HTTPConnection) -> bool:
        """The websocket's ``Origin`` is the page's own (or absent: not a browser)."""
        origin = conn.headers.get("origin")
        if origin is None:
            return True
        if self.origins is None:  # a wildcard bind: the page's origin is the host it was reached by
            return origin == f"http://{conn.headers.get('host', '')}"
        return origin in self.origins

    # --- HTTP -------------------------------------------------------------------------------
    def _forbidden(self) -> Response:
        return PlainTextResponse("403: this needs the console's token (the URL teleprim console printed)",
                                 status_code=403)

    async def page(self, request: Request) -> Response:
        """``GET /``: the page, and the token's cookie for the websocket and the API."""
        if not self.authorised(request):
            return self._forbidden()
        index = self.static_dir / "index.html"
        if not index.is_file():
            return PlainTextResponse("the console's page is not installed (static/index.html)", status_code=404,
                                     headers=PAGE_HEADERS)
        response = FileResponse(index, media_type="text/html", headers=PAGE_HEADERS)
        response.set_cookie(self.cookie, self.token, httponly=True, samesite="strict", path="/")
        return response

    def state(self) -> dict[str, Any]:
        """The session's state and the server's: clients and dropped frames by reason."""
        state = dict(self.session.state())
        state["operator_connected"] = self.operator is not None
        state["watchers"] = sum(c.role == WATCHER for c in self.clients)
        state["server"] = {"dropped": self.drops.counts(), "ticks": self.ticks,
                           "frames_dropped": sum(c.frames_dropped for c in self.clients),
                           "scheduling": self.scheduling}
        return state

    async def api_state(self, request: Request) -> Response:
        """``GET /api/state``: :meth:`state` as JSON."""
        if not self.authorised(request):
            return self._forbidden()
        return Response(_dumps(self.state()), media_type="application/json", headers={"Cache-Control": "no-store"})

    # --- websocket --------------------------------------------------------------------------
    def _refusal(self, websocket: WebSocket, role: str | None) -> tuple[int, str] | None:
        if not self.authorised(websocket):
            return CLOSE_TOKEN, "a valid token is needed"
        if not self.origin_allowed(websocket):
            return CLOSE_ORIGIN, "foreign origin"
        if role is None:
            return CLOSE_ROLE, "role must be operator or watch"
        if role == OPERATOR and self.operator is not None:
            return CLOSE_BUSY, "another operator is connected"
        if role == WATCHER and sum(c.role == WATCHER for c in self.clients) >= self.max_watchers:
            return CLOSE_FULL, "too many watchers"
        return None

    async def websocket(self, websocket: WebSocket) -> None:
        """``/ws?role=operator|watch``: hello, then state frames; control messages from the operator."""
        role = {"operator": OPERATOR, "watch": WATCHER, "watcher": WATCHER}.get(
            websocket.query_params.get("role", "watch"))
        refusal = self._refusal(websocket, role)
        if refusal is not None:
            await websocket.accept()
            await websocket.close(*refusal)
            return
        assert role is not None  # refused above
        client = Client(websocket, role)
        # Registered before the first await: a second operator's checks see this one.
        self.clients.add(client)
        if role == OPERATOR:
            self.operator = client
        sender: asyncio.Task | None = None
        try:
            await websocket.accept()
            if role == OPERATOR:
                # Optional in the session's API: leave the "operator absent" hold now rather
                # than at the first command.
                present = getattr(self.session, "operator_present", None)
                if present is not None:
                    present()
            client.offer({"type": "hello", "role": role, "scene": self.session.scene(),
                          "protocol": PROTOCOL_VERSION, "names": list(self.session.names)})
            sender = asyncio.create_task(client.run())
            while True:
                event = await websocket.receive()
                if event["type"] == "websocket.disconnect":
                    break
                text = event.get("text")
                await self._frame(client, text if text is not None else event.get("bytes", b""))
        except WebSocketDisconnect:
            pass
        finally:
            if sender is not None:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await sender
            self.clients.discard(client)
            if self.operator is client:
                self.operator = None
                self.session.operator_lost()

    async def _frame(self, client: Client, frame: str | bytes) -> None:
        try:
            message = self.protocol.parse(frame, client.role)
        except Dropped as exc:
            self.drops.drop(exc.reason)
            client.offer({"type": "error", "message": str(exc), "reason": exc.reason})
            return
        reply = await self.handlers(message)
        if reply is not None:
            client.offer(reply)

    async def _command(self, message: dict[str, Any]) -> dict[str, Any] | None:
        # No reply to a command: they come at the page's frame rate; the state shows the effect.
        if self.session.operator_command(self.protocol.velocity(message), self.protocol.stamp(message)):
            return None
        self.drops.drop("refused")
        return {"type": "error", "message": "command refused by the session", "reason": "refused"}

    async def _ping(self, message: dict[str, Any]) -> dict[str, Any]:
        return {"type": "pong", "t": message.get("t")}

    async def _control(self, message: dict[str, Any]) -> dict[str, Any]:
        # In a worker thread, one at a time: a reset or a learn job's start may take a while,
        # and the broadcast and the other clients must go on meanwhile.
        kind = message["type"]
        body = {k: v for k, v in message.items()}
        async with self._control_lock:
            try:
                result = await asyncio.to_thread(self.session.handle, body)
            except TeleprimError as exc:
                return {"type": "error", "request": kind, "message": str(exc)}
            except Exception as exc:  # a session bug must not take the server down
                log.exception("the session failed on a %s message", kind)
                return {"type": "error", "request": kind, "message": f"internal error: {type(exc).__name__}"}
        return {**(result or {}), "type": "reply", "request": kind}

    # --- broadcast --------------------------------------------------------------------------
    async def broadcast(self) -> None:
        """Send the state to every client :data:`STATE_HZ` times a second, serialised once a tick."""
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            due += self.period
            delay = due - loop.time()
            if delay < -self.period:  # fell behind (a long pause): no burst to catch up
                due = loop.time()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
            if not self.clients and not self.sinks:
                continue
            try:
                state = self.state()
                # tick: the frame's number (a client sees what it missed); server_time: when
                # it was made (time.monotonic), for a client on this machine to time its lag.
                text = _dumps({"type": "state", "tick": self.ticks, "server_time": time.monotonic(), **state})
            except Exception:  # a session bug must not stop the broadcast (logged, not every tick)
                self.state_errors += 1
                if self.state_errors in (1, 10) or self.state_errors % 10_000 == 0:
                    log.exception("session.state() failed (%d times)", self.state_errors)
                continue
            self.ticks += 1
            for client in tuple(self.clients):
                client.offer_state(text)
            for sink in self.sinks:
                try:
                    sink.log_state(state)
                except Exception:  # a sink's failure must not stop the broadcast either
                    self.sink_errors += 1
                    if self.sink_errors in (1, 10) or self.sink_errors % 10_000 == 0:
                        log.exception("a state sink failed (%d times)", self.sink_errors)

    @contextlib.asynccontextmanager
    async def lifespan(self, app: Starlette) -> AsyncIterator[None]:
        """Run :meth:`broadcast` while the server runs."""
        task = asyncio.create_task(self.broadcast())
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def create_app(session: Session, token: str, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
               state_hz: float = STATE_HZ, max_watchers: int = MAX_WATCHERS,
               static_dir: Path = STATIC_DIR, sinks: Sequence[StateSink] = ()) -> Starlette:
    """The console's ASGI app for ``session`` (:class:`ConsoleApp`; it is ``app.state.console``).

    Parameters
    ----------
    session : Session
        A ConsoleSession (its loop started by the caller).
    token : str
        The secret in the page's URL.
    host, port : str, int
        Where the app is served (the page's origin, the allowed ``Host`` header).
    state_hz, max_watchers, static_dir, sinks
        See :class:`ConsoleApp`.
    """
    console = ConsoleApp(session, token, host, port, state_hz=state_hz, max_watchers=max_watchers,
                         static_dir=static_dir, sinks=sinks)
    routes = [Route("/", console.page), Route("/api/state", console.api_state),
              WebSocketRoute("/ws", console.websocket),
              Mount("/static", StaticFiles(directory=console.static_dir, check_dir=False), name="static")]
    app = Starlette(routes=routes, lifespan=console.lifespan,
                    middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=_allowed_hosts(host))])
    app.state.console = console
    return app


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: a free one).

    Raises
    ------
    ArgumentError
        The address cannot be bound (in use, not this machine's), naming ``port`` or ``host``.
    """
    try:
        infos = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ArgumentError(f"host {host}: {exc.strerror}", parameter="host") from None
    family, _, _, _, address = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # Accepted connections inherit it: a slow reader's frames wait in at most this much of
    # the kernel's buffer (not megabytes, autotuned), then in the slot, which drops them.
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
    try:
        sock.bind(address)
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise ArgumentError(f"port {port} on {host}: {exc.strerror}", parameter="port") from None
    return sock


class _Server(uvicorn.Server):
    """uvicorn's server, whose application shutdown (the lifespan's end: the state broadcast
    stopped) runs on a forced exit too. A second Ctrl-C during the graceful shutdown forces
    the exit, and uvicorn then skips the lifespan's shutdown: asyncio cancels the lifespan at
    its end and starlette logs that as a traceback before the CLI's one line. The lifespan's
    shutdown is quick (a task cancelled), so it runs whatever the first part did."""

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        await super().shutdown(sockets)
        if self.force_exit:
            await self.lifespan.shutdown()


class ConsoleServer:
    """The console's app on uvicorn, on a socket bound at construction.

    Parameters
    ----------
    session : Session
        A ConsoleSession (started by the caller, closed by the caller).
    token : str or None
        The secret (default: :func:`new_token`).
    host, port : str, int
        Where to listen (port 0: a free one; :attr:`port` tells which).
    allow_remote : bool
        Allow a non-loopback ``host`` (:func:`check_bind`; :attr:`warning` says it).
    state_hz, max_watchers, static_dir, sinks
        See :class:`ConsoleApp`.
    """

    def __init__(self, session: Session, token: str | None = None, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, *, allow_remote: bool = False, state_hz: float = STATE_HZ,
                 max_watchers: int = MAX_WATCHERS, static_dir: Path = STATIC_DIR,
                 sinks: Sequence[StateSink] = ()) -> None:
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ArgumentError(f"port must be an integer in [0, 65535], got {port!r}", parameter="port")
        self.warning = check_bind(host, allow_remote)
        self.token = new_token() if token is None else token
        self.host = host
        self._socket = bind(host, port)
        self.port = int(self._socket.getsockname()[1])
        self.app = create_app(session, self.token, host, self.port, state_hz=state_hz,
                              max_watchers=max_watchers, static_dir=static_dir, sinks=sinks)
        self.console: ConsoleApp = self.app.state.console
        # No permessage-deflate: it would compress the one shared state text once per client.
        config = uvicorn.Config(self.app, ws="websockets-sansio", http="h11", lifespan="on",
                                ws_max_size=WS_MAX_SIZE, ws_per_message_deflate=False,
                                log_level="warning", access_log=False)
        self._server = _Server(config)
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's URL with the token (the host as bound; ``127.0.0.1`` for a wildcard bind)."""
        host = "127.0.0.1" if _is_wildcard(self.host) else self.host
        return f"http://{_netloc(host, self.port)}/?token={self.token}"

    def run(self) -> None:
        """Serve until SIGINT/SIGTERM (uvicorn's graceful shutdown) or :meth:`stop`, in the
        calling thread, under ``SCHED_FIFO`` at :data:`SERVER_PRIORITY` where allowed."""
        self.console.scheduling = real_time_priority(SERVER_PRIORITY, reset_on_fork=True)
        try:
            self._server.run(sockets=[self._socket])
        finally:
            self._socket.close()

    def start(self, timeout: float = 10.0) -> None:
        """Serve from a thread; return once the server accepts connections."""
        self._thread = threading.Thread(target=self.run, name="teleprim-console-server", daemon=True)
        self._thread.start()
        waited = 0.0
        while not self._server.started:
            if not self._thread.is_alive() or waited > timeout:
                raise RuntimeError("the console's server did not start")
            threading.Event().wait(0.01)
            waited += 0.01

    def stop(self, timeout: float = 10.0) -> None:
        """Stop a server :meth:`start` ed (its connections closed) and wait for its thread."""
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self) -> ConsoleServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def serve(session: Session, token: str | None = None, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
          allow_remote: bool = False, announce: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
          **options: Any) -> None:
    """Serve ``session`` until SIGINT/SIGTERM; ``announce`` gets the warning (if any) and the URL.

    Parameters
    ----------
    session : Session
        A started ConsoleSession (the caller closes it).
    token, host, port, allow_remote, options
        See :class:`ConsoleServer`.
    announce : callable
        Called with each line to show the user.
    """
    server = ConsoleServer(session, token, host, port, allow_remote=allow_remote, **options)
    if server.warning:
        announce(server.warning)
    announce(server.url)
    server.run()


__all__ = ["DEFAULT_PORT", "MAX_WATCHERS", "STATE_HZ", "ConsoleApp", "ConsoleServer", "FoxgloveState", "Session",
           "StateSink", "check_bind",
           "create_app", "is_loopback", "new_token", "page_origins", "serve"]
