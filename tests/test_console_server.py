"""The console's server as clients meet it: real uvicorn on 127.0.0.1, real websocket clients.

The security rules (token on every endpoint, the page's Origin, one operator, read-only
watchers), the protocol's refusals (malformed, oversized, NaN/Infinity, unknown types,
watchers' control messages: counted, the server goes on), ``GET /api/state``, the state
broadcast's rate and a slow watcher, first against :class:`FakeSession` (a test double of
the ConsoleSession API that records what the server calls), then against the real
ConsoleSession's 1 kHz loop: a held command goes stale after 100 ms, a dropped connection
stops the operator's axes, 20 watchers do not slow the loop. Last, ``teleprim console``'s
refusals and a real run of it.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from teleprim.cli import main
from teleprim.errors import TeleprimError
from teleprim.interfaces.console.protocol import MAX_MESSAGE_BYTES
from teleprim.interfaces.console.server import ConsoleServer

TOKEN = "test-token-0123456789abcdef"
NAMES = ("x", "y", "z")


class FakeSession:
    """The ConsoleSession API (console_protocol.md) with no loop: it records the server's calls.

    ``pad`` bytes of filler in the state make its frames large (the slow-watcher test).
    """

    def __init__(self, pad: int = 0) -> None:
        self.names = NAMES
        self.commands: list[list[float]] = []
        self.stamps: list[dict | None] = []
        self.messages: list[dict] = []
        self.lost = 0
        self.mode = "human-only"
        self.pad = os.urandom(pad // 2).hex()  # random: compression would not shrink it
        self._lock = threading.Lock()
        self._t0 = time.monotonic()

    def operator_command(self, velocity, stamp=None) -> bool:
        with self._lock:
            self.commands.append(list(velocity))
            self.stamps.append(stamp)
        return True

    def operator_lost(self) -> None:
        with self._lock:
            self.lost += 1

    def _mode(self, message: dict) -> dict:
        self.mode = message["mode"]
        return {"ok": True, "mode": self.mode}

    def _learn(self, message: dict) -> dict:
        raise TeleprimError("learn needs at least 2 recorded demos, have 0")

    def _broken(self, message: dict) -> dict:
        raise RuntimeError("a bug in the session")

    def handle(self, message: dict) -> dict:
        with self._lock:
            self.messages.append(dict(message))
        handler = {"mode": self._mode, "learn": self._learn, "autonomy": self._broken}.get(
            message["type"], lambda m: {"ok": True})
        return handler(message)

    def state(self) -> dict:
        axes = dict.fromkeys(NAMES, 0.0)
        return {"t": time.monotonic() - self._t0, "trial_time": None, "position": axes, "velocity": axes,
                "v_operator": axes, "v_agent": axes, "force": 0.0, "force_threshold": 5.0, "mode": self.mode,
                "gamma": dict.fromkeys(NAMES, 1.0), "operator_axes": list(NAMES), "autonomous": False,
                "clock": {"s": None, "rate": None, "learned_rate": None}, "holes_inserted": [], "n_holes": 4,
                "collisions": 0, "recording": False, "demos": 0, "trial": {"running": False, "index": 0},
                "learn": {"status": "idle", "progress": 0.0, "message": "", "model": None}, "study": None,
                "stats": {"cycles": 0, "overruns": 0}, "pad": self.pad}

    def scene(self) -> dict:
        return {"names": list(NAMES), "units": "mm"}


@pytest.fixture
def static_dir(tmp_path: Path) -> Path:
    """A page of our own: the server's tests do not depend on the page's files."""
    d = tmp_path / "static"
    d.mkdir()
    (d / "index.html").write_text("<!doctype html><title>console</title>\n")
    (d / "app.js").write_text("// app\n")
    return d


@pytest.fixture
def fake() -> FakeSession:
    return FakeSession()


@pytest.fixture
def server(fake: FakeSession, static_dir: Path) -> Iterator[ConsoleServer]:
    """The real server on a free loopback port, stopped even when the test fails."""
    srv = ConsoleServer(fake, TOKEN, "127.0.0.1", 0, static_dir=static_dir)
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


def http(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    """Status, headers and body of a GET (an error status is returned, not raised)."""
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def base(srv: ConsoleServer) -> str:
    return f"http://127.0.0.1:{srv.port}"


def ws_url(srv: ConsoleServer, role: str = "operator", token: str | None = TOKEN) -> str:
    query = f"?role={role}" + (f"&token={token}" if token is not None else "")
    return f"ws://127.0.0.1:{srv.port}/ws{query}"


def api_state(srv: ConsoleServer) -> dict[str, Any]:
    status, _, body = http(f"{base(srv)}/api/state?token={TOKEN}")
    assert status == 200
    return json.loads(body)


def wait_for(condition, timeout: float = 5.0) -> bool:
    """Poll ``condition()`` until true or ``timeout`` s; its last value."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)
    return bool(condition())


async def refused_code(url: str, **kwargs: Any) -> int | None:
    """The close code of a websocket the server refuses; None if it sends a message first."""
    async with connect(url, **kwargs) as ws:
        try:
            await asyncio.wait_for(ws.recv(), 5)
        except ConnectionClosed as exc:
            return exc.rcvd.code if exc.rcvd is not None else None
    return None


async def hello(ws) -> dict[str, Any]:
    """The first message: hello (state frames may follow at once)."""
    message = json.loads(await asyncio.wait_for(ws.recv(), 5))
    assert message["type"] == "hello"
    return message


async def next_of(ws, kind: str, timeout: float = 5.0) -> dict[str, Any]:
    """The next message of type ``kind`` (skipping state frames and others)."""
    deadline = time.monotonic() + timeout
    while True:
        message = json.loads(await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.01)))
        if message["type"] == kind:
            return message


# --- HTTP: the page and the state endpoint -----------------------------------------------------
def test_http_endpoints_refuse_a_wrong_or_missing_token(server: ConsoleServer) -> None:
    for path in ("/", "/api/state"):
        for query in ("", "?token=", "?token=wrong-token-0123456789abc", f"?token={TOKEN}x"):
            status, _, body = http(base(server) + path + query)
            assert status == 403, (path, query)
            assert b"token" in body
        assert http(base(server) + path, {"Authorization": "Bearer nope"})[0] == 403
        assert http(base(server) + path, {"Cookie": f"teleprim_token_{server.port}=nope"})[0] == 403
        # A right token in another port's cookie is not this console's.
        assert http(base(server) + path, {"Cookie": f"teleprim_token_1={TOKEN}"})[0] == 403
    # The page's own assets are public package files.
    assert http(base(server) + "/static/app.js")[0] == 200


def test_page_sets_a_strict_cookie_that_then_authorises(server: ConsoleServer) -> None:
    status, headers, body = http(f"{base(server)}/?token={TOKEN}")
    assert status == 200 and b"<title>console</title>" in body
    cookie = headers["set-cookie"]
    assert cookie.startswith(f"teleprim_token_{server.port}={TOKEN};")
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    # The URL holds the token: no Referer to other sites, no framing by another page.
    assert headers["referrer-policy"] == "no-referrer" and headers["x-frame-options"] == "DENY"
    assert http(f"{base(server)}/api/state", {"Cookie": f"teleprim_token_{server.port}={TOKEN}"})[0] == 200
    assert http(f"{base(server)}/api/state", {"Authorization": f"Bearer {TOKEN}"})[0] == 200


def test_a_foreign_host_header_is_refused(server: ConsoleServer) -> None:
    # DNS rebinding: a page of evil.example resolved to 127.0.0.1 sends its own Host.
    assert http(f"{base(server)}/api/state?token={TOKEN}", {"Host": f"evil.example:{server.port}"})[0] == 400
    assert http(f"{base(server)}/api/state?token={TOKEN}", {"Host": f"localhost:{server.port}"})[0] == 200


def test_api_state_has_the_issue_fields(server: ConsoleServer, fake: FakeSession) -> None:
    state = api_state(server)
    for key in ("t", "position", "mode", "clock", "holes_inserted", "collisions", "recording", "demos",
                "operator_connected", "watchers"):
        assert key in state, key
    assert set(state["position"]) == set(NAMES)
    assert state["operator_connected"] is False and state["watchers"] == 0
    assert state["server"]["dropped"]["total"] == 0


def test_the_server_thread_runs_real_time_where_the_os_allows_it(server: ConsoleServer) -> None:
    from teleprim.interfaces.live import normal_priority, real_time_priority

    allowed = []

    def probe() -> None:  # a thread of its own, back to normal before it ends
        allowed.append(real_time_priority(1) == "fifo")
        normal_priority()

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    assert api_state(server)["server"]["scheduling"] == ("fifo" if allowed[0] else "normal")


# --- the websocket's security -----------------------------------------------------------------
def test_websocket_refuses_a_wrong_or_missing_token(server: ConsoleServer, fake: FakeSession) -> None:
    async def run() -> None:
        for role in ("operator", "watch"):
            assert await refused_code(ws_url(server, role, token=None)) == 4401
            assert await refused_code(ws_url(server, role, token="wrong-token-0123456789abc")) == 4401
        # The cookie the page set is enough.
        headers = {"Cookie": f"teleprim_token_{server.port}={TOKEN}"}
        async with connect(ws_url(server, "watch", token=None), additional_headers=headers) as ws:
            assert (await hello(ws))["role"] == "watcher"

    asyncio.run(run())
    assert fake.lost == 0 and fake.commands == []  # the session never heard of the refused ones


def test_websocket_refuses_a_foreign_origin(server: ConsoleServer, fake: FakeSession) -> None:
    async def run() -> None:
        for origin in ("http://evil.example", f"http://evil.example:{server.port}", "null",
                       f"https://127.0.0.1:{server.port}", f"http://127.0.0.1:{server.port + 1}"):
            assert await refused_code(ws_url(server), origin=origin) == 4403, origin
        for origin in (f"http://127.0.0.1:{server.port}", f"http://localhost:{server.port}"):
            async with connect(ws_url(server), origin=origin) as ws:
                message = await hello(ws)
                assert message["role"] == "operator" and message["protocol"] == 1
                assert message["scene"]["names"] == list(NAMES)

    asyncio.run(run())
    assert wait_for(lambda: fake.lost == 2)  # each accepted operator's leaving was reported; the refused ones not


def test_one_operator_at_a_time(server: ConsoleServer, fake: FakeSession) -> None:
    async def run() -> None:
        first = await connect(ws_url(server))
        await hello(first)
        assert await refused_code(ws_url(server)) == 4409
        assert api_state(server)["operator_connected"] is True
        async with connect(ws_url(server, "watch")) as watcher:  # watchers are still welcome
            assert (await hello(watcher))["role"] == "watcher"
        await first.close()
        assert await asyncio.to_thread(wait_for, lambda: fake.lost == 1)
        async with connect(ws_url(server)) as second:
            assert (await hello(second))["role"] == "operator"
            await second.send(json.dumps({"type": "command", "v": {"x": 5.0}, "seq": 1}))
            await second.send(json.dumps({"type": "ping", "t": 1.0}))
            await next_of(second, "pong")

    asyncio.run(run())
    assert fake.commands[-1] == [5.0, 0.0, 0.0]
    assert wait_for(lambda: fake.lost == 2)


def test_watchers_are_read_only(server: ConsoleServer, fake: FakeSession) -> None:
    async def run() -> None:
        async with connect(ws_url(server, "watch")) as ws:
            await hello(ws)
            for message in ({"type": "command", "v": {"x": 1.0}}, {"type": "mode", "mode": "agent-sync"},
                            {"type": "trial", "action": "start"}, {"type": "autonomy", "on": True}):
                await ws.send(json.dumps(message))
                error = await next_of(ws, "error")
                assert error["reason"] == "watcher"
            await ws.send(json.dumps({"type": "ping", "t": 42.5}))
            assert (await next_of(ws, "pong"))["t"] == 42.5
            assert api_state(server)["watchers"] == 1

    asyncio.run(run())
    assert fake.commands == [] and fake.messages == []
    assert api_state(server)["server"]["dropped"]["watcher"] == 4


def test_bad_frames_are_counted_and_ignored(server: ConsoleServer, fake: FakeSession) -> None:
    bad = [
        ("malformed", "{not json"),
        ("malformed", ""),
        ("non-finite", '{"type": "command", "v": {"x": NaN}}'),
        ("non-finite", '{"type": "command", "v": {"x": Infinity}}'),
        ("non-finite", '{"type": "command", "v": {"y": -Infinity}}'),
        ("non-finite", '{"type": "command", "v": {"x": 1e400}}'),
        ("non-finite", '{"type": "ping", "t": NaN}'),
        ("oversized", json.dumps({"type": "command", "v": {"x": 1.0}, "pad": "x" * MAX_MESSAGE_BYTES})),
        ("not-object", "[1, 2, 3]"),
        ("not-object", "3.5"),
        ("unknown-type", '{"type": "shutdown"}'),
        ("unknown-type", '{"v": {"x": 1}}'),
        ("invalid", '{"type": "command", "v": {"w": 1.0}}'),
        ("invalid", '{"type": "command", "v": {"x": "fast"}}'),
        ("invalid", '{"type": "command", "v": {"x": true}}'),
        ("invalid", '{"type": "command"}'),
        ("invalid", '{"type": "authority", "gamma": {"y": 1.5}}'),
        ("invalid", '{"type": "authority", "gamma": {"y": -0.1}}'),
        ("invalid", '{"type": "mode", "mode": "telepathy"}'),
        ("invalid", '{"type": "trial", "action": "explode"}'),
        ("invalid", '{"type": "record", "action": "reset"}'),
        ("invalid", '{"type": "study", "action": "start", "subject": "../../etc"}'),
        ("invalid", '{"type": "learn", "components": 2.5}'),
        ("binary", b"\x00\x01"),
    ]

    async def run() -> None:
        async with connect(ws_url(server), max_size=None, max_queue=None) as ws:
            await hello(ws)
            for reason, frame in bad:
                await ws.send(frame)
                error = await next_of(ws, "error")
                assert error["reason"] == reason, frame
            # The server goes on: a good command is taken, the state keeps coming.
            await ws.send(json.dumps({"type": "command", "v": {"y": -20.0}, "seq": 7, "unknown": [1]}))
            await ws.send(json.dumps({"type": "ping", "t": 3}))
            await next_of(ws, "pong")
            await next_of(ws, "state")

    asyncio.run(run())
    assert fake.commands == [[0.0, -20.0, 0.0]] and fake.messages == []
    dropped = api_state(server)["server"]["dropped"]
    for reason in {r for r, _ in bad}:
        assert dropped[reason] == sum(r == reason for r, _ in bad), reason
    assert dropped["total"] == len(bad)


def test_control_messages_reach_the_session_and_its_refusals_come_back(server: ConsoleServer,
                                                                       fake: FakeSession) -> None:
    async def run() -> None:
        async with connect(ws_url(server)) as ws:
            await hello(ws)
            await ws.send(json.dumps({"type": "mode", "mode": "agent-sync", "extra": 1}))
            reply = await next_of(ws, "reply")
            assert reply == {"type": "reply", "request": "mode", "ok": True, "mode": "agent-sync"}
            await ws.send(json.dumps({"type": "learn"}))
            error = await next_of(ws, "error")
            assert error["request"] == "learn" and "at least 2" in error["message"]
            assert (await next_of(ws, "state"))["mode"] == "agent-sync"
            # A bug in the session is an error reply; the server goes on.
            await ws.send(json.dumps({"type": "autonomy", "on": True}))
            error = await next_of(ws, "error")
            assert error["request"] == "autonomy" and error["message"] == "internal error: RuntimeError"
            await ws.send(json.dumps({"type": "ping", "t": 5}))
            await next_of(ws, "pong")

    asyncio.run(run())
    assert [m["type"] for m in fake.messages] == ["mode", "learn", "autonomy"]
    assert fake.messages[0] == {"type": "mode", "mode": "agent-sync"}


def test_watchers_beyond_the_limit_are_refused(fake: FakeSession, static_dir: Path) -> None:
    srv = ConsoleServer(fake, TOKEN, "127.0.0.1", 0, static_dir=static_dir, max_watchers=2)
    srv.start()
    try:
        async def run() -> None:
            first = [await connect(ws_url(srv, "watch")) for _ in range(2)]
            for ws in first:
                await hello(ws)
            assert await refused_code(ws_url(srv, "watch")) == 4429
            assert await refused_code(ws_url(srv, "conductor")) == 4400  # not a role
            async with connect(ws_url(srv)) as op:  # the operator is not a watcher
                assert (await hello(op))["role"] == "operator"
            for ws in first:
                await ws.close()

        asyncio.run(run())
    finally:
        srv.stop()


def test_binding_rules() -> None:
    from teleprim.errors import ArgumentError
    from teleprim.interfaces.console.server import check_bind, is_loopback, page_origins

    assert all(map(is_loopback, ("127.0.0.1", "127.0.0.2", "localhost", "::1", "[::1]")))
    assert not any(map(is_loopback, ("0.0.0.0", "192.0.2.1", "example.org", "::")))
    assert check_bind("127.0.0.1", allow_remote=False) is None
    with pytest.raises(ArgumentError, match="allow_remote") as info:
        check_bind("0.0.0.0", allow_remote=False)
    assert info.value.parameter == "host"
    assert "warning" in (check_bind("0.0.0.0", allow_remote=True) or "")
    assert page_origins("127.0.0.1", 8765) == {"http://127.0.0.1:8765", "http://localhost:8765",
                                               "http://[::1]:8765"}
    assert page_origins("192.0.2.1", 80) == {"http://192.0.2.1:80"}
    assert page_origins("0.0.0.0", 8765) is None  # the request's own host, checked per request


async def count_states(ws, seconds: float) -> float:
    """State frames a second received over ``seconds`` (after those already queued)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.2:  # what arrived before the window
        await asyncio.wait_for(ws.recv(), 2)
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        message = json.loads(await asyncio.wait_for(ws.recv(), 2))
        n += message["type"] == "state"
    return n / (time.monotonic() - t0)


def test_a_slow_watcher_loses_frames_not_the_others(static_dir: Path) -> None:
    fake = FakeSession(pad=60_000)  # 60 kB frames fill the slow one's socket buffers quickly
    srv = ConsoleServer(fake, TOKEN, "127.0.0.1", 0, static_dir=static_dir)
    srv.start()
    try:
        async def run() -> tuple[float, list[int]]:
            # max_queue=1 and no recv(): this watcher stops reading after a frame.
            slow = await connect(ws_url(srv, "watch"), max_size=None, max_queue=1)
            async with connect(ws_url(srv, "watch"), max_size=None) as fast:
                await hello(fast)
                rate = await count_states(fast, 3.0)
                dropped = sorted(c.frames_dropped for c in srv.console.clients)
            slow.transport.abort()
            return rate, dropped

        rate, dropped = asyncio.run(run())
        assert rate >= 60.0
        # The slow one lost frames (its slot replaced), the fast one none or few: a tenth of the
        # slow one's at most (on a loaded machine the fast reader misses a few of its own).
        assert dropped[-1] > 50 and 10 * dropped[0] <= dropped[-1], dropped
    finally:
        srv.stop()


def test_state_reaches_every_client_at_60_hz_or_more(server: ConsoleServer) -> None:
    async def run() -> list[float]:
        clients = [await connect(ws_url(server, "operator" if i == 0 else "watch")) for i in range(4)]
        try:
            return list(await asyncio.gather(*(count_states(ws, 1.5) for ws in clients)))
        finally:
            for ws in clients:
                await ws.close()

    rates = asyncio.run(run())
    assert min(rates) >= 60.0, rates


# --- against the real ConsoleSession: its 1 kHz loop ------------------------------------------
@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, ConsoleServer]]:
    """A ConsoleSession (human-only: every axis the operator's) and its server, shared by this
    module's tests (its loop process takes seconds to start), both stopped even when a test
    fails. Each test leaves no operator connected."""
    from teleprim.data.synth import synth_rig
    from teleprim.interfaces.console.runtime import ConsoleSession

    root = tmp_path_factory.mktemp("live")
    session = ConsoleSession(synth_rig(), None, root / "data")
    srv = ConsoleServer(session, TOKEN, "127.0.0.1", 0, static_dir=root)
    session.start()
    try:
        srv.start()
        try:
            yield session, srv
        finally:
            srv.stop()
    finally:
        session.close()


def v_operator(session: Any, axis: str = "x") -> float:
    return float(session.state()["v_operator"][axis])


def poll_until(condition, timeout: float) -> float | None:
    """The monotonic time ``condition()`` first held (polled every 0.2 ms), None after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return time.monotonic()
        time.sleep(2e-4)
    return None


def test_a_held_command_goes_stale_after_100_ms(live: tuple[Any, ConsoleServer]) -> None:
    session, srv = live
    timeout, dt = session.command_timeout, session.dt
    assert timeout == pytest.approx(0.1)

    async def run() -> tuple[float, float, float]:
        async with connect(ws_url(srv)) as ws:
            await hello(ws)
            await ws.send(json.dumps({"type": "trial", "action": "start"}))
            assert (await next_of(ws, "reply"))["request"] == "trial"
            sent = time.monotonic()
            await ws.send(json.dumps({"type": "command", "v": {"x": 40.0}, "seq": 1}))
            seen = await asyncio.to_thread(poll_until, lambda: v_operator(session) == 40.0, 1.0)
            zero = await asyncio.to_thread(poll_until, lambda: v_operator(session) == 0.0, 1.0)
            assert seen is not None and zero is not None
            await asyncio.sleep(0.05)
            await ws.send(json.dumps({"type": "trial", "action": "stop"}))
            await next_of(ws, "reply")
            return sent, seen, zero

    sent, seen, zero = asyncio.run(run())
    assert seen - sent < 0.5  # taken (on a loaded machine the server's process waits for a core)
    # Zero again within the timeout of its sending, as this test sees it through the state the
    # loop publishes (a margin for a loaded machine, where this thread's polls come late: one
    # run beside CI saw the command only 9 ms before its zero). The record below is the
    # cycle-exact check of how long it was held.
    assert seen <= zero <= sent + timeout + 0.5, (zero - sent, zero - seen)
    # The loop's own record, cycle by cycle: never held longer than 100 ms + one cycle. The
    # timeout runs from the server's receipt, so the loop, which takes the command a little
    # later (from the server's process), holds it that much less.
    record = session.last_trial
    held = record.t[record.v_operator[:, 0] != 0.0]
    assert held.size > 0 and np.all(record.v_operator[:, 1:] == 0.0)
    assert timeout - 0.02 <= held[-1] - held[0] + dt <= timeout + dt + 1e-9, held[-1] - held[0]
    assert session.stats()["stale_cycles"] > 0


def test_the_state_echoes_the_stamp_of_the_command_the_loop_applies(live: tuple[Any, ConsoleServer]) -> None:
    """A command's ``seq`` and ``sent`` (the page's clock) come back in the state frames of
    the cycles that apply it, the newest command's once it arrives, and none once it is stale:
    the page measures its own input lag from them."""
    session, srv = live

    async def run() -> tuple[list[Any], list[Any]]:
        async with connect(ws_url(srv)) as ws:
            await hello(ws)
            echoes = []
            for seq in (11, 12, 13):
                await ws.send(json.dumps({"type": "command", "v": {"y": 5.0}, "seq": seq, "sent": 1.7e12 + seq}))
                # The frames that follow show the previous command until the loop takes this one.
                for _ in range(200):
                    st = await next_of(ws, "state")
                    if st["command"] is not None and st["command"]["seq"] == seq:
                        break
                echoes.append(st["command"])
            # Commands without a stamp, kept fresh (every 20 ms, for 0.3 s): nothing to echo,
            # not the last stamp seen.
            for _ in range(15):
                await ws.send(json.dumps({"type": "command", "v": {"y": 0.0}}))
                await asyncio.sleep(0.02)
            # (The session's state itself: frames queued in the socket meanwhile are older.)
            unstamped = session.state()["command"]
            await asyncio.sleep(session.command_timeout + 0.1)
            return echoes, [unstamped, session.state()["command"]]

    echoes, after = asyncio.run(run())
    assert echoes == [{"seq": k, "sent": 1.7e12 + k} for k in (11, 12, 13)]
    # Fresh commands without a stamp, then no command (stale): nothing to echo.
    assert after == [None, None]


def test_a_dropped_connection_stops_the_operators_axes(live: tuple[Any, ConsoleServer]) -> None:
    session, srv = live

    async def run() -> tuple[float, float | None]:
        ws = await connect(ws_url(srv))
        await hello(ws)
        for k in range(10):  # commands at the page's rate, then the line goes dead
            await ws.send(json.dumps({"type": "command", "v": {"z": 30.0}, "seq": k}))
            await asyncio.sleep(0.02)
        assert v_operator(session, "z") == 30.0
        absent["before"] = session.stats()["absent_cycles"]
        await ws.send(json.dumps({"type": "command", "v": {"z": 30.0}, "seq": 10}))
        ws.transport.abort()  # no close frame: a dropped connection
        cut = time.monotonic()
        stopped = await asyncio.to_thread(poll_until, lambda: v_operator(session, "z") == 0.0, 1.0)
        return cut, stopped

    absent: dict[str, int] = {}
    cut, stopped = asyncio.run(run())
    # Stopped by the lost connection (the session holds: absent cycles), before the last
    # command, sent as the line went dead, would have gone stale.
    assert stopped is not None and stopped - cut < 0.1, stopped and stopped - cut
    assert wait_for(lambda: api_state(srv)["operator_connected"] is False, 2.0)
    assert session.stats()["absent_cycles"] > absent["before"]
    time.sleep(0.05)  # the servo settles
    before = session.state()["position"]["z"]
    time.sleep(0.3)
    assert session.state()["position"]["z"] == pytest.approx(before, abs=0.01)  # no drift (mm)

    async def reconnect() -> None:  # the session goes on with the next operator
        async with connect(ws_url(srv)) as ws:
            await hello(ws)
            await ws.send(json.dumps({"type": "command", "v": {"z": -30.0}, "seq": 1}))
            assert await asyncio.to_thread(poll_until, lambda: v_operator(session, "z") == -30.0, 1.0)

    asyncio.run(reconnect())


def test_malformed_input_never_stops_the_loop(live: tuple[Any, ConsoleServer]) -> None:
    session, srv = live
    cycles = session.stats()["cycles"]

    async def run() -> None:
        async with connect(ws_url(srv), max_queue=None) as ws:  # it reads none of the errors
            await hello(ws)
            for frame in ('{"type": "command", "v": {"x": NaN}}', '{"type": "command", "v": {"x": 1e999}}',
                          "x" * 5000, "]", '{"type": "command", "v": {"q": 1}}') * 20:
                await ws.send(frame)
            await ws.send(json.dumps({"type": "command", "v": {"x": 10.0}}))
            assert await asyncio.to_thread(poll_until, lambda: v_operator(session) == 10.0, 1.0)

    asyncio.run(run())
    state = api_state(srv)
    assert state["server"]["dropped"]["total"] == 100
    assert state["stats"]["cycles"] > cycles and state["stats"]["errors"] == 0
    assert all(np.isfinite(list(state["position"].values())))


def loop_health(session: Any, seconds: float) -> tuple[float, float]:
    """The loop's real-time factor and fraction of overrun cycles over the next ``seconds``."""
    before, t0 = session.stats(), time.monotonic()
    time.sleep(seconds)
    after, wall = session.stats(), time.monotonic() - t0
    cycles = after["cycles"] - before["cycles"]
    return cycles * session.dt / wall, (after["overruns"] - before["overruns"]) / max(cycles, 1)


@pytest.mark.slow
def test_twenty_watchers_do_not_slow_the_loop(live: tuple[Any, ConsoleServer]) -> None:
    session, srv = live
    time.sleep(0.3)
    rtf_alone, overruns_alone = loop_health(session, 2.0)
    result: dict[str, Any] = {}

    async def run() -> None:
        clients = [await connect(ws_url(srv, "watch")) for _ in range(20)]
        try:
            await asyncio.sleep(0.3)
            counting = asyncio.gather(*(count_states(ws, 2.5) for ws in clients))
            result["health"] = await asyncio.to_thread(loop_health, session, 2.0)
            result["rates"] = await counting
            result["watchers"] = api_state(srv)["watchers"]
        finally:
            for ws in clients:
                await ws.close()

    asyncio.run(run())
    rtf, overruns = result["health"]
    print(f"alone: RTF {rtf_alone:.4f}, overruns {overruns_alone:.2%}; 20 watchers: RTF {rtf:.4f}, "
          f"overruns {overruns:.2%}, state {min(result['rates']):.1f}-{max(result['rates']):.1f} Hz, "
          f"skipped {session.stats()['skipped']:.3f} s")
    assert result["watchers"] == 20
    assert min(result["rates"]) >= 60.0
    # The loop keeps to the wall clock with them as without (the machine is shared: a margin),
    # and skips no time. The fraction of overrun cycles is a speed measure, bench/console.py's
    # (1 operator and 20 watchers over 60 s): as an assertion here it failed CI at 2.5 % on a
    # noisy host with the loop otherwise on time.
    assert abs(rtf - 1.0) <= 0.02 and rtf >= rtf_alone - 0.01
    assert session.stats()["skipped"] == 0.0


# --- the command line ---------------------------------------------------------------------------
def test_cli_refuses_a_remote_host_without_allow_remote(capsys) -> None:
    assert main(["console", "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--host 0.0.0.0" in err[0] and "--allow-remote" in err[0]


def test_cli_refuses_a_missing_model_file(tmp_path: Path, capsys) -> None:
    missing = tmp_path / "nope.json"
    assert main(["console", "--model", str(missing), "--data", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(missing) in err[0]


def test_cli_refuses_a_bad_rig_file(tmp_path: Path, capsys) -> None:
    rig = tmp_path / "rig.json"
    rig.write_text('{"units": "mm"}')
    assert main(["console", "--rig", str(rig), "--data", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(rig) in err[0]


@pytest.mark.slow
def test_cli_serves_until_interrupted(tmp_path: Path) -> None:
    """``teleprim console`` as a user runs it: the URL on stdout, the API behind the token,
    Ctrl-C stops it with one line and no traceback."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "teleprim", "console", "--port", "0", "--data",
                             str(tmp_path / "data")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and "/?token=" in url, url
        origin, token = url.split("/?token=")
        assert len(token) >= 40  # secrets.token_urlsafe(32)
        status, _, body = http(f"{origin}/api/state?token={token}")
        assert status == 200 and set(json.loads(body)["position"]) == set(NAMES)
        assert http(f"{origin}/api/state")[0] == 403
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0] and "Traceback" not in err, err


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _running(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended


@pytest.mark.parametrize("gap", [0.05, pytest.param(0.5, marks=pytest.mark.slow)])
def test_cli_two_ctrl_c_stop_it_with_one_line_and_end_the_loop_process(tmp_path: Path, gap: float) -> None:
    """A user who presses Ctrl-C twice: the second during the shutdown (uvicorn's forced
    exit; or, later, while the session closes) changes nothing: one line, no traceback, exit
    status 130 as for one, and the loop process is gone."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "teleprim", "console", "--port", "0", "--data",
                             str(tmp_path / "data")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), url
        children = _children(proc.pid)
        assert children, "the loop process"
        proc.send_signal(signal.SIGINT)
        time.sleep(gap)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted by SIGINT; the console stopped" in lines[0] and "Traceback" not in err, err
    deadline = time.monotonic() + 5
    while any(_running(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_running(c) for c in children), children


def test_cli_refuses_a_port_in_use(tmp_path: Path, capsys) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["console", "--port", str(port), "--data", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--port {port}" in err[0] and "in use" in err[0]


def test_cli_refuses_a_model_that_learning_would_replace(tmp_path: Path, capsys) -> None:
    data = tmp_path / "data"
    data.mkdir()
    model = data / "model.json"  # where the console's learn job writes
    model.write_text("{}")
    assert main(["console", "--model", str(model), "--data", str(data)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(model) in err[0]
    assert model.read_text() == "{}"


@pytest.mark.parametrize("units, refused", [("m", True), ("mm", False)])
def test_cli_refuses_a_metres_model_on_the_mm_rig(tmp_path: Path, capsys, rhythmic, units, refused) -> None:
    """A model in another unit than the rig's is one line, exit 2, before any loop or port;
    one in the rig's unit gets past the check (to the port in use here)."""
    import dataclasses
    import socket

    from teleprim.io import json_ready

    model = tmp_path / f"model_{units}.json"
    model.write_text(json.dumps(json_ready(dataclasses.replace(rhythmic, units=units).to_dict())))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["console", "--model", str(model), "--port", str(port), "--data", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    if refused:
        assert err[0].endswith(f"{model} is in m, teleprim synth's rig in mm: learn it in mm or give a rig in m")
    else:
        assert f"--port {port}" in err[0] and "in use" in err[0]


# --- Foxglove ------------------------------------------------------------------------------------

class MovingSession(FakeSession):
    """A FakeSession whose peg moves along x at 10 mm/s and whose contact force is 4.25 N."""

    def state(self) -> dict:
        state = super().state()
        x = 10.0 * state["t"]
        return {**state, "position": {"x": x, "y": 5.0, "z": -2.0}, "force": 4.25,
                "velocity": {"x": 10.0, "y": 0.0, "z": 0.0}, "clock": {**state["clock"], "s": 0.5}}


async def _foxglove_messages(port: int, topics: list[str], expect: int) -> list[tuple[str, int, bytes]]:
    """A Foxglove WebSocket client: subscribe to ``topics``, return the first ``expect``
    messages (topic, log time ns, payload)."""
    async with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        channels: dict[str, dict] = {}
        while not set(topics) <= set(channels):
            frame = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(frame, str) and (op := json.loads(frame))["op"] == "advertise":
                channels.update({c["topic"]: c for c in op["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": k, "channelId": channels[topic]["id"]} for k, topic in enumerate(topics)]}))
        received = []
        while len(received) < expect:
            frame = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(frame, bytes) and frame[0] == 0x01:  # Message Data
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                received.append((topics[sub], log_time, frame[13:]))
        return received


def test_the_state_tick_is_served_to_foxglove_without_console_clients(static_dir: Path) -> None:
    from teleprim.data.synth import synth_rig
    from teleprim.interfaces.console.server import FoxgloveState
    from teleprim.interfaces.foxglove import FoxgloveLive

    session = MovingSession()
    live = FoxgloveLive(synth_rig(), NAMES, "127.0.0.1", 0)
    srv = ConsoleServer(session, TOKEN, "127.0.0.1", 0, static_dir=static_dir,
                        sinks=[FoxgloveState(live, NAMES)])
    srv.start()
    try:
        received = asyncio.run(_foxglove_messages(live.port, ["/teleprim/force", "/teleprim/velocity",
                                                              "/teleprim/peg_pose"], 30))
    finally:
        srv.stop()
        live.close()
    by_topic: dict[str, list[tuple[int, bytes]]] = {}
    for topic, log_time, payload in received:
        by_topic.setdefault(topic, []).append((log_time, payload))
    assert set(by_topic) == {"/teleprim/force", "/teleprim/velocity", "/teleprim/peg_pose"}
    assert all(json.loads(p) == {"force": 4.25} for _, p in by_topic["/teleprim/force"])
    assert json.loads(by_topic["/teleprim/velocity"][0][1]) == {"x": 10.0, "y": 0.0, "z": 0.0}
    # One message per tick, at the state's time: 60-90 a second, each newer than the last.
    times = np.array([t for t, _ in by_topic["/teleprim/force"]]) * 1e-9
    assert np.all(np.diff(times) > 0)
    assert 1 / 90 * 0.8 <= float(np.median(np.diff(times))) <= 1 / 30
    assert srv.console.sink_errors == 0 and srv.console.ticks >= len(times)


def test_cli_refuses_a_foxglove_port_in_use(tmp_path: Path, capsys) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["console", "--foxglove", str(port), "--port", "0", "--data", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"foxglove port {port}" in err[0] and "Traceback" not in err[0]
    assert main(["console", "--foxglove", "70000", "--data", str(tmp_path / "d")]) == 2
    assert "--foxglove must be in [0, 65535]" in capsys.readouterr().err
