"""The console's page in a real browser: Playwright driving Debian's chromium against a real
``teleprim console`` (a subprocess on a free port of 127.0.0.1, a temporary ``--data``).

What a person at the station meets: the held keys move the peg at the page's speed and a
release (or a lost focus) stops it; the top view's drag moves it toward the pointer; a second
tab only watches; a page without the token is refused; and the paper's workflow in one
session: five timed demos scripted through the page, four learned with the page's button,
then an agent-synchronized trial in which the script replays the held-out fifth's y at the
learned pace (bench/sharing_quality.py's "y at 1x") and the agent, on x and z, inserts
without a collision.
"""

from __future__ import annotations

import json
import os
import random
import re
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
# The page's keyboard speed at 1x (static/input.js: KEY_FRACTION of the rig's velocity limit) and
# its fine factor (Shift).
KEY_FRACTION, FINE = 0.24, 0.25
# Set to a folder (e.g. docs) to save the page's screenshots there.
SHOTS = os.environ.get("TELEPRIM_CONSOLE_SCREENSHOTS")

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="Debian's chromium (/usr/bin/chromium) is not installed: apt-get install chromium")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(predicate: Callable[[], Any], timeout: float, what: str, every: float = 0.05) -> Any:
    """The first truthy value of ``predicate()`` within ``timeout`` seconds, else fail saying ``what``."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(every)


class Console:
    """A ``teleprim console`` subprocess: its URL and its state endpoint."""

    def __init__(self, data: Path, model: Path | None = None) -> None:
        self.port = free_port()
        self.token = secrets.token_urlsafe(24)
        self.base = f"http://127.0.0.1:{self.port}"
        cmd = [sys.executable, "-m", "teleprim", "console", "--port", str(self.port), "--data", str(data),
               "--token", self.token]
        if model is not None:
            cmd += ["--model", str(model)]
        # Its own session: the server and its learn worker are stopped together at the end.
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.output: list[str] = []
        self._drain = threading.Thread(target=self._read, daemon=True)
        self._drain.start()
        try:
            self.url = wait_until(self._printed_url, 60, f"the console to print its URL; output: {self.output}")
            wait_until(self._answers, 30, "GET /api/state to answer")
        except BaseException:
            self.close()
            raise

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line.rstrip())

    def _printed_url(self) -> str | None:
        if self.proc.poll() is not None:
            pytest.fail(f"teleprim console exited with {self.proc.returncode}: {self.output}")
        for line in self.output:
            m = re.search(r"http://127\.0\.0\.1:\d+/\?token=\S+", line)
            if m:
                return m.group(0)
        return None

    def _answers(self) -> bool:
        try:
            self.state()
            return True
        except (OSError, urllib.error.URLError):
            return False

    def state(self) -> dict[str, Any]:
        req = urllib.request.Request(f"{self.base}/api/state", headers={"Authorization": f"Bearer {self.token}"})
        with urllib.request.urlopen(req, timeout=5) as r:
            return json.loads(r.read())

    def position(self) -> dict[str, float]:
        return self.state()["position"]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        # Whatever the server started in its session (a learn worker) goes with it.
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._drain.join(5)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    try:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
    finally:
        pw.stop()


@pytest.fixture(scope="module")
def console(tmp_path_factory) -> Iterator[Console]:
    """A console without a model (human-only), shared by the short tests of this file."""
    c = Console(tmp_path_factory.mktemp("console_data"))
    try:
        yield c
    finally:
        c.close()


def open_station(context: Any, url: str, role: str = "operator") -> Any:
    """A page of the station, connected, with the role it reports."""
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("document.getElementById('conn').dataset.state === 'connected'", timeout=15000)
    page.wait_for_function("window.teleprimConsole && window.teleprimConsole.state() !== null"
                           " && window.teleprimConsole.ready()", timeout=15000)
    time.sleep(0.5)   # the first frames compile the 3-D view's shaders
    assert page.locator("#role").inner_text() == f"role: {role}"
    page.errors = errors  # type: ignore[attr-defined]
    return page


@pytest.fixture
def station(browser, console) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    page = open_station(context, console.url)
    try:
        yield page
        assert page.errors == [], f"errors on the page: {page.errors}"
    finally:
        context.close()
        # The operator is gone: its axes stop (nothing held carries over to the next test).
        time.sleep(0.15)


def shoot(page: Any, name: str) -> None:
    """A screenshot of the page's content (not the empty viewport below it) into SHOTS."""
    if SHOTS:
        # Full resolution for the picture (a software-GL 3-D view draws at half resolution).
        ratio = page.evaluate("window.teleprimConsole.health().pixelRatio")
        page.evaluate("window.teleprimConsole.setPixelRatio(1)")
        time.sleep(0.5)
        height = page.evaluate("Math.ceil(document.querySelector('main').getBoundingClientRect().bottom) + 4")
        page.screenshot(path=str(Path(SHOTS) / name), clip={"x": 0, "y": 0, "width": 1600, "height": height})
        page.evaluate(f"window.teleprimConsole.setPixelRatio({ratio})")


def hold(page: Any, key: str, seconds: float) -> float:
    """Hold ``key`` for ``seconds``; the seconds from pressing to releasing, as measured here."""
    t0 = time.monotonic()
    page.keyboard.down(key)
    time.sleep(seconds)
    page.keyboard.up(key)
    return time.monotonic() - t0


def settled(console: Console, wait: float = 0.5) -> tuple[dict[str, float], dict[str, float]]:
    """The position now and ``wait`` seconds later."""
    a = console.position()
    time.sleep(wait)
    return a, console.position()


def drift(a: dict[str, float], b: dict[str, float]) -> float:
    return max(abs(b[k] - a[k]) for k in a)


def at_rest(console: Console, timeout: float = 5.0) -> dict[str, float]:
    """The position once it has stopped changing (a released key's last commands can land a few
    hundred ms late on a loaded machine, so a fixed sleep is not a rest)."""
    def still() -> dict[str, float] | None:
        a, b = settled(console, 0.2)
        return b if drift(a, b) < 0.05 else None
    return wait_until(still, timeout, "the peg to come to rest")


def key_speed(page: Any) -> float:
    return KEY_FRACTION * float(page.evaluate("window.teleprimConsole.scene().velocity_limit"))


# --- what a person meets ------------------------------------------------------------------------

def test_held_keys_move_the_peg_at_the_page_speed_and_release_stops_it(station, console):
    speed = key_speed(station)
    time.sleep(0.2)
    # D: +x for one second, at about the page's key speed (the loop's latency costs a little).
    x0 = console.position()["x"]
    held = hold(station, "KeyD", 1.0)
    time.sleep(0.15)
    dx = console.position()["x"] - x0
    assert 0.6 * speed < dx < 1.1 * held * speed, (dx, held, speed)
    # Released: no drift over 0.5 s.
    a, b = settled(console)
    assert drift(a, b) < 0.05, (a, b)
    # Shift: the fine speed, a quarter of it.
    x0 = console.position()["x"]
    station.keyboard.down("Shift")
    held = hold(station, "KeyA", 1.0)
    station.keyboard.up("Shift")
    time.sleep(0.15)
    dx = console.position()["x"] - x0
    assert -1.1 * held * FINE * speed < dx < -0.6 * FINE * speed, (dx, held, speed)
    # Q: y falls (toward the plate: a short press, the surface may be close).
    y0 = console.position()["y"]
    hold(station, "KeyQ", 0.25)
    time.sleep(0.15)
    assert console.position()["y"] < y0 - 2.0
    a, b = settled(console)
    assert drift(a, b) < 0.05, (a, b)
    # E: back up.
    y0 = console.position()["y"]
    hold(station, "KeyE", 0.4)
    time.sleep(0.15)
    assert console.position()["y"] > y0 + 0.5 * 0.4 * speed


def test_the_page_measures_its_input_lag_from_the_echoed_stamps(station, console):
    """While a key is held the page shows its input lag (a command's send to the state that
    shows the loop applying it, from the stamps the state echoes); at rest it shows none."""
    station.keyboard.down("KeyD")
    t0 = time.monotonic()
    try:
        wait_until(lambda: station.evaluate("window.teleprimConsole.inputLag()") is not None, 3,
                   "the page to measure its input lag")
        time.sleep(0.3)
        lag = station.evaluate("window.teleprimConsole.inputLag()")
        shown = station.locator("#input-lag").inner_text()
        applied = console.state()["command"]
    finally:
        station.keyboard.up("KeyD")
        # Back about where it was (how long D was held depends on the machine's load; the rig
        # has no x limit, and the later tests aim in the top view from where this leaves it).
        hold(station, "KeyA", time.monotonic() - t0)
    # Positive (the state comes after the command went out) and far below the stale timeout's
    # scale of trouble (a command that took seconds would be wrong, not slow).
    assert 0.0 < lag < 2000.0, lag
    assert re.fullmatch(r"\d+", shown), shown
    assert applied is not None and applied["seq"] > 0 and applied["sent"] > 1e12
    wait_until(lambda: station.evaluate("window.teleprimConsole.inputLag()") is None, 3, "no lag at rest")
    wait_until(lambda: station.locator("#input-lag").inner_text() == "–", 3, "the readout to show none")


def test_losing_focus_while_a_key_is_held_stops_the_peg(station, console):
    station.keyboard.down("KeyW")
    time.sleep(0.4)
    z_moving = console.position()["z"]
    # The window loses focus with W still down (the keyup goes elsewhere): the page sends a zero.
    station.evaluate("window.dispatchEvent(new Event('blur'))")
    time.sleep(0.15)
    try:
        a, b = settled(console)
        assert a["z"] > z_moving, "W moved the peg toward +z before the blur"
        assert drift(a, b) < 0.05, (a, b)
    finally:
        station.keyboard.up("KeyW")
    hold(station, "KeyS", 0.4)   # back where it was, about


def test_drag_in_the_top_view_moves_the_peg_toward_the_pointer(station, console):
    hold(station, "KeyE", 0.3)   # clear of the plate
    p0 = at_rest(console)
    # Toward the workspace's middle: the earlier tests of this file leave the peg where their
    # keys took it, and how far depends on the machine's load (the input-lag test holds D until
    # the page has measured a lag). Aimed outward from near the +x limit, the pointer fell off
    # the canvas and the page started no drag at all (moved = 0.0).
    target = {"x": p0["x"] + (-30.0 if p0["x"] > 0 else 30.0), "z": p0["z"] + (-20.0 if p0["z"] > 0 else 20.0)}
    px = station.evaluate(f"window.teleprimConsole.topViewPixel({target['x']}, {target['z']})")
    hit = station.evaluate(f"document.elementFromPoint({px['x']}, {px['y']})?.id")
    assert hit == "topview", f"the drag target {target} is at pixel {px}, over {hit!r}, not the top view"
    station.mouse.move(px["x"], px["y"])
    station.mouse.down()
    try:
        # A velocity toward the pointer, not a jump: the first state that shows it moving shows
        # it partway (polled, not after a fixed sleep: on a loaded machine the pointer's first
        # command can take longer than a few cycles to arrive), there after 2 s more.
        moved, deadline = 0.0, time.monotonic() + 5.0
        while moved <= 0.5 and time.monotonic() < deadline:
            time.sleep(0.02)
            p1 = console.position()
            moved = ((p1["x"] - p0["x"]) ** 2 + (p1["z"] - p0["z"]) ** 2) ** 0.5
        assert 0.5 < moved < 0.8 * 36.06, moved
        # There within a few seconds (about 2 on a quiet machine: the gain's exponential
        # approach). The pixel grid of the top view (a few px/mm) bounds how exactly a pointer
        # aims.
        def near() -> dict[str, float] | None:
            p = console.position()
            return p if abs(p["x"] - target["x"]) < 1.5 and abs(p["z"] - target["z"]) < 1.5 else None
        wait_until(near, 6.0, f"the peg to reach the pointer at {target}")
        p2 = at_rest(console)   # and stopped there: inside the drag's dead band it is sent zero
        assert near() is not None, (p2, target)
        assert abs(p2["y"] - p0["y"]) < 0.2, "a drag in the top view moves only x and z"
    finally:
        station.mouse.up()
    a, b = settled(console)
    assert drift(a, b) < 0.05, (a, b)


def test_a_second_tab_watches_read_only(station, console):
    watcher = open_station(station.context, console.url, role="watcher")
    assert watcher.locator("#rec-start").is_disabled()
    assert watcher.locator("#mode").is_disabled()
    assert watcher.locator("#authority input[type=range]").first.is_disabled()
    assert station.locator("#rec-start").is_enabled(), "the first tab keeps the controls"
    # The watcher's keys move nothing; it sees the state live.
    a = console.position()
    hold(watcher, "KeyD", 0.5)
    time.sleep(0.1)
    assert drift(a, console.position()) < 0.05
    assert watcher.evaluate("window.teleprimConsole.state().watchers") >= 1
    hold(station, "KeyD", 0.3)
    time.sleep(0.2)
    x = console.position()["x"]
    wait_until(lambda: abs(watcher.evaluate("window.teleprimConsole.state().position.x") - x) < 0.5, 2,
               "the watcher's view to follow the operator's move")
    watcher.close()


def test_a_page_without_the_token_is_refused(browser, console):
    context = browser.new_context()   # no cookie from an earlier visit
    try:
        page = context.new_page()
        for path in ("/", "/?token=" + "x" * 43):
            response = page.goto(console.base + path)
            assert response is not None and response.status == 403, path
        # Nothing of the station was served: no state reached this page.
        assert page.evaluate("typeof window.teleprimConsole") == "undefined"
    finally:
        context.close()


def test_the_page_shows_the_rig_and_the_readouts(station, console):
    scene = station.evaluate("window.teleprimConsole.scene()")
    n = len(scene["holes"])
    assert n >= 1
    assert station.locator("#holes").inner_text().strip().endswith(f"0/{n}")
    assert station.locator("#mode-now").inner_text().startswith(console.state()["mode"])
    # The axes' drivers, the keyboard map and a live state rate.
    assert "operator" in station.locator("#drivers").inner_text()
    assert station.locator(".keymap").inner_text().count("−") >= 3
    wait_until(lambda: int(station.locator("#state-rate").inner_text()) >= 30, 3, "a state rate of 30 Hz or more")
    # The 3-D view draws (WebGL in chromium) and its camera presets switch.
    assert station.evaluate("window.teleprimConsole.has3d()")
    station.click("#cam-oblique")
    assert station.evaluate("window.teleprimConsole.cameraPreset()") == "oblique"
    station.click("#cam-reset")
    assert station.evaluate("window.teleprimConsole.cameraPreset()") == "default"
    # A request the session refuses (no model: no agent-sync) is said on the page, and the mode
    # selector springs back to what the session runs.
    station.select_option("#mode", "agent-sync")
    wait_until(lambda: station.locator("#error").inner_text().strip(), 3, "the refusal on the page")
    wait_until(lambda: station.locator("#mode").input_value() == "human-only", 3, "the selector back on human-only")
    assert console.state()["mode"] == "human-only"
    # A frame the server drops (unknown type, a non-number velocity) shows in the page's counter.
    before = console.state()["server"]["dropped"]["total"]
    station.evaluate("""() => { const c = window.teleprimConsole.connection;
                                c.send({ type: "no such type" });
                                c.send({ type: "command", v: { x: "fast" }, seq: 1 }); }""")
    wait_until(lambda: console.state()["server"]["dropped"]["total"] >= before + 2, 3, "the server to drop both")

    def shown() -> int:
        m = re.search(r"server (\d+)", station.locator("#dropped").inner_text())
        return int(m.group(1)) if m else -1

    wait_until(lambda: shown() >= before + 2, 3, "the page's dropped counter to show them")


# --- the paper's workflow through the page: record, learn, share -------------------------------

# A scripted operator in the page: waypoints followed through the page's own command path (its
# scripted source, summed and sent like the keys), and the replay of a recorded y for the
# shared trial.
AUTOPILOT = """
(() => {
  const tc = window.teleprimConsole;
  // A command set on the script's frame or timer lapses after TTL ms: a stall of the page's
  // main thread (a loaded machine) stops the peg instead of holding the last velocity.
  const TTL = 60;
  // The largest correction toward a planned or recorded position (units/s).
  const MAX_CORRECTION = 10;
  const clamp = (u, m) => Math.max(-m, Math.min(m, u));
  // A plan's clock when the command the state in hand shows applied was sent: lag(now, tau,
  // s) is given each frame the page's time (ms), the plan's clock then and the state; the
  // state echoes the applied command's `sent` (the page's clock, ms since the epoch), and a
  // log of (page time, plan time) maps it back to the plan's time then. The peg's position in
  // that state is where the plan's commands up to then have taken it. Without an echo (no
  // command applied yet) the plan's time now.
  const lagEchoed = () => {
    const log = [];
    return (now, tau, s) => {
      const pn = now / 1000;
      log.push([pn, tau]);
      while (log.length > 2 && log[1][0] < pn - 3) log.shift();
      const sent = s.command && s.command.sent;
      if (!Number.isFinite(sent)) return tau;
      const at = (sent - performance.timeOrigin) / 1000;
      let j = log.length - 1;
      while (j > 0 && log[j - 1][0] >= at) j--;
      if (j === 0) return log[0][1];
      const [p0, t0] = log[j - 1], [p1, t1] = log[j];
      return p1 > p0 ? t0 + ((at - p0) / (p1 - p0)) * (t1 - t0) : t1;
    };
  };
  window.autopilot = {
    // Waypoints [[x, y, z], ...] at `speed` (units/s), each reached within tol and at rest,
    // but for the bottoms of the bores (passed within 3 tol); resolves with the track
    // [[t, x, y, z], ...] (t in s from the start).
    follow(points, speed, tol) {
      return new Promise((resolve) => {
        let i = 0; const track = []; const t0 = performance.now();
        const timer = setInterval(() => {
          const s = tc.state(), p = s.position, v = s.velocity;
          track.push([(performance.now() - t0) / 1000, p.x, p.y, p.z]);
          const d = points[i].map((w, k) => w - [p.x, p.y, p.z][k]);
          const n = Math.hypot(...d);
          // At a bore's bottom (lower than the point before): passing by; above a hole: within
          // tol and at rest, before going down and after coming up (the learned motion then
          // holds x and z while the peg is in the bore).
          const bottom = i > 0 && points[i][1] < points[i - 1][1] - 1;
          const there = bottom ? n < 3 * tol : n < tol && Math.hypot(v.x, v.y, v.z) < 3;
          if (there && ++i >= points.length) {
            clearInterval(timer); tc.scripted.set(null); resolve(track); return;
          }
          const u = Math.min(speed, 5 * n) / Math.max(n, 1e-9);   // slow down into the waypoint
          tc.scripted.set({ x: d[0] * u, y: d[1] * u, z: d[2] * u }, TTL);
        }, 20);
      });
    },
    // A timed demo, as a steady person gives it: from the peg's position through `points`,
    // segment k (to points[k]) of minimum-jerk shape lasting seg[k] s, then a rest of
    // dwell[k] s, the command computed at every animation frame from the plan: the plan's
    // velocity plus `gain` (1/s) times the peg's distance from where the plan had it when
    // the command that the peg's state shows applied was sent, bounded by MAX_CORRECTION
    // (lagEchoed: compared with the plan's position now, a state tens to hundreds of ms old
    // under load would push the peg on past the plan, into the bores' bottoms). The plan's own clock advances by each
    // frame's interval, at most TTL: in a stall of the page (a loaded machine) the peg moves
    // on with the last command for up to TTL and stops, and the plan waits with it instead
    // of jumping ahead. Resolves with the track [[tau, x, y, z], ...] (tau: the plan's
    // clock, s) once the last rest is over.
    timed(points, seg, dwell, gain) {
      return new Promise((resolve) => {
        const s0 = tc.state(); const track = [];
        const knots = [[s0.position.x, s0.position.y, s0.position.z]];
        const starts = []; let T = 0;
        for (let k = 0; k < points.length; k++) { starts.push(T); T += seg[k] + dwell[k]; knots.push(points[k]); }
        const ref = (tau) => {
          let k = 0;
          while (k + 1 < starts.length && tau >= starts[k + 1]) k++;
          const a = knots[k], b = knots[k + 1];
          const u = Math.max(0, Math.min(1, (tau - starts[k]) / seg[k]));
          const f = u * u * u * (10 - 15 * u + 6 * u * u), df = 30 * u * u * (1 - u) * (1 - u) / seg[k];
          const moving = tau - starts[k] < seg[k];
          return [a.map((w, i) => w + f * (b[i] - w)), a.map((w, i) => (moving ? df * (b[i] - w) : 0))];
        };
        const lag = lagEchoed();
        let tau = 0, last = null;
        const frame = (now) => {
          if (last !== null) tau += Math.min(Math.max(now - last, 0), TTL) / 1000;
          last = now;
          const s = tc.state(), p = [s.position.x, s.position.y, s.position.z];
          track.push([tau, ...p]);
          if (tau >= T) { tc.scripted.set(null); resolve(track); return; }
          const [rs] = ref(lag(now, tau, s)), [, v] = ref(tau);
          const e = rs.map((w, i) => gain * (w - p[i]));
          const n = Math.hypot(...e), c = n > MAX_CORRECTION ? MAX_CORRECTION / n : 1;
          tc.scripted.set({ x: v[0] + c * e[0], y: v[1] + c * e[1], z: v[2] + c * e[2] }, TTL);
          requestAnimationFrame(frame);
        };
        requestAnimationFrame(frame);
      });
    },
    // The operator's y replayed from a recording (t [s], y, vy), as the paper's person
    // repeating the task and bench/sharing_quality.py's ReplayOperator: the recorded
    // velocity (feed-forward, as the demos' plan), and where the recording is at rest
    // (|vy| < REST) `gain` (1/s) times the distance to the recorded y, bounded by
    // MAX_CORRECTION; computed at every animation frame; x and z are the agent's. The
    // replay's clock starts with the trial and advances by each frame's interval, at most
    // TTL, like the demos' plan: a stall of the page pauses the person instead of making
    // them lunge after the recording. Resolves when the trial ends or `seconds` after its
    // start on that clock, with the track [[tau, x, y, z, collisions, holes inserted,
    // autonomous, trial time], ...].
    replayY(t, y, vy, gain, seconds) {
      const REST = 5;
      return new Promise((resolve) => {
        const out = []; let started = false, i = 0, tau = 0, last = null;
        const end = () => { tc.scripted.set(null); resolve(out); };
        const frame = (now) => {
          const s = tc.state(), p = s.position, tt = s.trial_time;
          if (!s.trial.running || tt === null) {
            if (started) { end(); return; }
            requestAnimationFrame(frame);
            return;
          }
          if (started) tau += Math.min(Math.max(now - last, 0), TTL) / 1000;
          started = true; last = now;
          out.push([tau, p.x, p.y, p.z, s.collisions, s.holes_inserted.length, s.autonomous, tt]);
          if (tau > seconds) { end(); return; }
          const tr = Math.min(tau, t[t.length - 1]);
          while (i + 2 < t.length && t[i + 1] <= tr) i++;
          const w = Math.max(0, Math.min(1, (tr - t[i]) / (t[i + 1] - t[i])));
          const yr = y[i] + w * (y[i + 1] - y[i]);
          const vr = tau >= t[t.length - 1] ? 0 : vy[i] + w * (vy[i + 1] - vy[i]);
          const u = Math.abs(vr) >= REST ? vr : vr + clamp(gain * (yr - p.y), MAX_CORRECTION);
          tc.scripted.set({ x: 0, y: u, z: 0 }, TTL);
          requestAnimationFrame(frame);
        };
        requestAnimationFrame(frame);
      });
    },
  };
})();
"""

#: The y replay's correction toward the recorded y (1/s): low enough for the page's 50 Hz
#: commands and the network's delay (the loop's own replay uses 20 at 1 kHz).
REPLAY_GAIN = 5.0
#: The demos' mean speed along a segment (model units/s; a minimum-jerk segment peaks at
#: 1.875 times it).
DEMO_SPEED = 40.0
#: Seed of the demos' timing (TELEPRIM_BROWSER_SEED): each demo's speed, as a person's varies.
SEED = int(os.environ.get("TELEPRIM_BROWSER_SEED", "0"))


def state_of(page: Any) -> dict[str, Any]:
    return page.evaluate("window.teleprimConsole.state()")


def demo_path(scene: dict[str, Any], hover: float, deep: float) -> list[list[float]]:
    """Above the first hole, into every hole in the rig's order, back above the first."""
    names = scene["names"]
    ix, iy, iz = names.index("x"), names.index("y"), names.index("z")
    holes = [(h["centre"][ix], h["centre"][iz]) for h in scene["holes"]]
    surface = scene["holes"][0]["centre"][iy]
    path = []
    for x, z in holes:
        path += [[x, surface + hover, z], [x, surface - deep, z], [x, surface + hover, z]]
    path.append([holes[0][0], surface + hover, holes[0][1]])
    return path


def demo_timing(path: list[list[float]], rng: random.Random) -> tuple[list[float], list[float]]:
    """A person's timing of ``path``: each segment's duration (s) at about
    :data:`DEMO_SPEED` with its own +-10 % and the demo's own pace (+-8 %), and the rests after
    each point (longer above a hole, where the peg settles before going down)."""
    pace = rng.uniform(0.92, 1.08)
    seg, dwell = [], []
    for k, (a, b) in enumerate(zip([path[-1], *path[:-1]], path)):
        d = sum((u - w) ** 2 for u, w in zip(a, b)) ** 0.5
        seg.append(max(0.5, d / DEMO_SPEED) * pace * rng.uniform(0.9, 1.1))
        bottom = k > 0 and b[1] < path[k - 1][1] - 1
        dwell.append((0.15 if bottom else 0.4) * pace * rng.uniform(0.9, 1.1))
    return seg, dwell


#: How far short of and past the planned depth a demo may reach in a bore (model units): a
#: steady person's demo goes where it means to and stays clear of the bottom (12.5 mm past the
#: planned depth). With the state's echo of the applied command's stamp the script's demos go
#: 0.3-2.1 mm past it (docs/console.md); estimating the state's delay instead, up to 12 mm.
DEPTH_SHORT, DEPTH_OVER = 1.5, 5.0


def bore_depths(demo_csv: Path, scene: dict[str, Any]) -> list[float]:
    """A recorded demo's deepest point below the plate in each hole (within its radius in
    the plane), model units, in the rig's order."""
    import numpy as np

    from teleprim.data.demos import load_demo

    demo = load_demo(demo_csv)
    names = scene["names"]
    ix, iy, iz = names.index("x"), names.index("y"), names.index("z")
    X = demo.X
    out = []
    for h in scene["holes"]:
        c = h["centre"]
        near = np.hypot(X[:, ix] - c[ix], X[:, iz] - c[iz]) < h["radius"]
        out.append(float(c[iy] - X[near, iy].min()) if near.any() else float("nan"))
    return out


def replay_profile(demo_csv: Path, names: list[str], duration: float) -> tuple[list[float], list[float], list[float]]:
    """A recorded demo's y over time retimed to ``duration`` (the learned cycle's): t, y, vy."""
    import numpy as np

    from teleprim.data.demos import load_demo

    demo = load_demo(demo_csv)
    t = demo.t - demo.t[0]
    t = t * (duration / t[-1])
    y = demo.X[:, names.index("y")]
    return t.tolist(), y.tolist(), np.gradient(y, t).tolist()


@pytest.mark.slow
def test_record_learn_and_share_through_the_page(browser, tmp_path):
    """Five demos of one waypoint cycle scripted through the page (each at its own speed, as
    a person's, and each reaching every bore to the planned depth: a steady person's), four
    kept and learned with the page's button, the fifth held out; then an agent-sync trial
    from the demos' start in which the script replays the fifth's y at the learned pace and
    the agent drives x and z: it inserts, and nothing collides."""
    from teleprim.learning.model import load_model

    data = tmp_path / "data"
    console = Console(data)
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    rng = random.Random(SEED)
    try:
        # The script's loop runs on the page's main thread, which a software-GL 3-D view
        # (headless chromium) slows to ~13 Hz with pauses of half a second: the page's own
        # option turns the 3-D view off (the top view and the gauge stay), but for screenshots.
        page = open_station(context, console.url + ("" if SHOTS else "&view3d=off"))
        page.evaluate(AUTOPILOT)
        scene = page.evaluate("window.teleprimConsole.scene()")
        names = scene["names"]
        depth = scene["holes"][0]["depth"]
        # Halfway down the bores: inserted (5 mm deep counts), clear of their bottoms.
        path = demo_path(scene, hover=12.0, deep=0.5 * depth)
        # Five demos of one cycle, each with its own timing (the EM aligns them).
        saved = []
        for i in range(5):
            page.evaluate("([p, s]) => window.autopilot.follow(p, s, 0.4)", [path[-1:], 100.0])
            page.click("#rec-start")
            wait_until(lambda: state_of(page)["recording"], 5, "the recording to start")
            seg, dwell = demo_timing(path, rng)
            page.evaluate("([p, a, b, g]) => window.autopilot.timed(p, a, b, g)", [path, seg, dwell, REPLAY_GAIN])
            page.click("#rec-stop")
            wait_until(lambda i=i: state_of(page)["demos"] == i + 1 and not state_of(page)["recording"], 10,
                       f"demo {i + 1} to be saved")
            saved.append(sorted(data.glob("demo_*.csv"))[-1])
        # The demos are a steady person's: each reached every bore to the planned depth and
        # no deeper.
        depths = [bore_depths(f, scene) for f in saved]
        print(f"demos' depth in each bore (planned {0.5 * depth:g}): {[[round(d, 2) for d in r] for r in depths]}")
        for k, row in enumerate(depths):
            assert all(0.5 * depth - DEPTH_SHORT <= d <= 0.5 * depth + DEPTH_OVER for d in row), (k, row)
        # The fifth is held out: read, then discarded with the page's button (learn takes
        # every demo of the folder).
        held_out = tmp_path / "held_out.csv"
        held_out.write_bytes(saved[-1].read_bytes())
        page.click("#rec-discard")
        wait_until(lambda: state_of(page)["demos"] == 4, 10, "the fifth demo to be discarded")
        assert not saved[-1].exists() and page.locator("#demos").inner_text() == "4"
        # Learn, with the page's button; the page stays live meanwhile (state keeps coming).
        page.click("#learn")
        wait_until(lambda: state_of(page)["learn"]["status"] in ("running", "done"), 10, "the learn job to start")
        t_live = state_of(page)["t"]
        learned = wait_until(lambda: (state_of(page)["learn"]["status"] in ("done", "failed")) and state_of(page),
                             300, "the learn job to finish", every=0.5)
        assert learned["learn"]["status"] == "done", learned["learn"]
        assert learned["t"] > t_live, "the state kept coming while the model was learned"
        assert page.locator("#learn-progress").evaluate("e => e.value") == pytest.approx(1.0)
        model = load_model(learned["learn"]["model"] or data / "model.json")
        if SHOTS:   # the station after learning, from the paper's oblique webcam (Sec. 4.3)
            page.click("#cam-oblique")
            time.sleep(0.8)
            shoot(page, "console_station.png")
            page.click("#cam-reset")
        # Agent-sync with the operator on y only, from the demos' start (where the fifth began).
        t, y, vy = replay_profile(held_out, names, model.phase.duration)
        start = load_demo_start(held_out, names)
        page.evaluate("([p, s]) => window.autopilot.follow(p, s, 0.3)", [[start], 100.0])
        page.select_option("#mode", "agent-sync")
        wait_until(lambda: state_of(page)["mode"] == "agent-sync", 5, "agent-sync mode")
        for axis, who in (("x", "agent"), ("z", "agent"), ("y", "operator")):
            page.locator(f"#authority .axis:has(.name:text-is('{axis}')) button[data-who={who}]").click()
        wait_until(lambda: state_of(page)["gamma"] == {"x": 0.0, "y": 1.0, "z": 0.0}, 5, "y to the operator")
        assert "x: agent" in page.locator("#drivers").inner_text()
        # The replay waits for the trial (started, not awaited: evaluate would wait for the
        # promise) and follows the trial's clock from its start.
        page.evaluate("(a) => { window.driven = window.autopilot.replayY(...a); }",
                      [t, y, vy, REPLAY_GAIN, t[-1] + 3.0])
        page.click("#trial-start")
        wait_until(lambda: state_of(page)["trial"]["running"], 5, "the trial to start")
        if SHOTS:
            wait_until(lambda: len(state_of(page)["holes_inserted"]) >= 1, 30, "a first hole for the screenshot")
            time.sleep(0.6)
            shoot(page, "console_shared_trial.png")
        track = page.evaluate("window.driven")   # the replay's end: the trial's or its own
        if state_of(page)["trial"]["running"]:
            page.click("#trial-stop")
        last = wait_until(lambda: not state_of(page)["trial"]["running"] and state_of(page)["trial"]["last"], 10,
                          "the trial's summary")
        (tmp_path / "trial_track.json").write_text(json.dumps({"track": track, "replay": [t, y, vy]}))
        # Where the trial's collisions and insertions happened (for the message of a failure).
        changes = [row for prev, row in zip(track, track[1:]) if row[4:6] != prev[4:6]]
        print(f"workflow seed {SEED}: holes {last['holes_inserted']}, collisions {last['collisions']}, "
              f"trial {last['execution_time']:.1f} s, learned cycle {model.phase.duration:.1f} s, "
              f"page frame gap max {max(b[7] - a[7] for a, b in zip(track, track[1:])):.3f} s (trial time)")
        assert last["mode"] == "agent-sync"
        # The trial's own counts (a trial's events count from its start), strictly: at least
        # one hole inserted by the agent, no collision at all.
        assert len(last["holes_inserted"]) >= 1, (last, changes[:12])
        assert last["collisions"] == 0, (last, changes[:12])
        assert page.errors == [], page.errors   # type: ignore[attr-defined]
    finally:
        context.close()
        console.close()


def load_demo_start(demo_csv: Path, names: list[str]) -> list[float]:
    """A recorded demo's first position as [x, y, z]."""
    from teleprim.data.demos import load_demo

    X0 = load_demo(demo_csv).X[0]
    return [float(X0[names.index(a)]) for a in ("x", "y", "z")]


# A standard-mapping gamepad the page reads through navigator.getGamepads() (headless chromium
# has no device to plug in): window.fakePad's axes and buttons, as the Gamepad API gives them.
FAKE_GAMEPAD = """
window.fakePad = { id: "test pad (STANDARD GAMEPAD)", index: 0, connected: true, mapping: "standard",
                   axes: [0, 0, 0, 0], buttons: Array.from({ length: 17 }, () => ({ pressed: false, value: 0 })),
                   timestamp: 0 };
navigator.getGamepads = () => [window.fakePad];
"""


def test_the_gamepad_moves_only_while_the_deadman_is_held(browser, console):
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    context.add_init_script(FAKE_GAMEPAD)
    try:
        page = open_station(context, console.url)
        speed = key_speed(page)
        hold(page, "KeyE", 0.3)   # clear of the plate
        at_rest(console)          # and at rest (a fixed sleep is not, under load)
        # Left stick right, no deadman: nothing moves.
        page.evaluate("window.fakePad.axes[0] = 1")
        a, b = settled(console, 0.6)
        assert drift(a, b) < 0.05, (a, b)
        assert "released" in page.locator("#gamepad").inner_text()
        # Deadman (RB) held: +x at the full stick speed.
        x0 = console.position()["x"]
        t0 = time.monotonic()
        page.evaluate("window.fakePad.buttons[5] = { pressed: true, value: 1 }")
        t1 = time.monotonic()
        time.sleep(0.8)
        assert "HELD" in page.locator("#gamepad").inner_text()
        t2 = time.monotonic()
        page.evaluate("window.fakePad.buttons[5] = { pressed: false, value: 0 }")
        held = time.monotonic() - t0
        time.sleep(0.15)
        dx = console.position()["x"] - x0
        # Held at least from the press's return to the release's call (t1..t2), at most from
        # the press's call to the release's return (a loaded machine delays each by up to
        # seconds); the pad is polled at the page's 50 Hz tick: a tick or two more at the end.
        assert 0.5 * (t2 - t1) * speed < dx < 1.1 * (held + 0.1) * speed, (dx, t2 - t1, held, speed)
        # Deadman released with the stick still pushed: it stops.
        a, b = settled(console)
        assert drift(a, b) < 0.05, (a, b)
        # Inside the stick's dead zone nothing moves, even with the deadman held.
        page.evaluate("window.fakePad.axes[0] = 0.05; window.fakePad.buttons[4] = { pressed: true, value: 1 }")
        a, b = settled(console)
        assert drift(a, b) < 0.05, (a, b)
        page.evaluate("window.fakePad.buttons[4] = { pressed: false, value: 0 }; window.fakePad.axes[0] = 0")
        assert page.errors == [], page.errors   # type: ignore[attr-defined]
    finally:
        context.close()
        time.sleep(0.15)
