"""The console live: input-to-slave latency, the loop's real-time factor and overruns with one
operator and 20 watchers, and the state rate every client sees.

Run: ``python bench/console.py [--seconds 60] [--watchers 20] [--probes 200] [--model M.json | --no-model]``

This process runs what ``teleprim console`` runs: a ConsoleSession (the MuJoCo slave at 1 kHz
and, with a model, the agent-synchronized agent; by default a model learned here from four
``teleprim synth`` demos) and the console's server on a free loopback port. The clients run
in a second process, as browsers would: one operator and ``--watchers`` watchers, real
websockets over loopback. Three phases:

1. **baseline**: no client for ``--baseline`` seconds: the loop's real-time factor and
   overruns alone;
2. **latency**: the watchers connected, a trial running, the operator sends ``--probes``
   steps of the y velocity (to +-20 mm/s and back to 0, 60 ms apart). A step's latency is
   from the client's send (``time.monotonic``: one clock for every process on Linux) to the
   first cycle of the trial's record (``session.last_trial``) whose commanded operator
   velocity changed. The record is in loop time; it is put on the wall clock by the least
   delay between a published state's loop time and the moment this process sees it
   (:class:`Poller`), which counts the publishing delay in (a conservative estimate);
3. **load**: ``--seconds`` with the operator sending commands at 50 Hz (the page's rate) and
   every watcher reading: the loop's real-time factor (cycles x dt over wall time) and
   fraction of overrun cycles over the phase, from ``session.stats()``; each client's state
   frames a second (frames made during the window, by the frame's ``server_time``, so a
   backlog drained late does not count as rate) and their lag behind the server.

The operator and the watchers are two processes (a browser tab is a process of its own):
one Python process reading 21 sockets at 90 Hz on this machine would time its own backlog.

The issue's targets are printed beside the measures. Timing on a shared machine measures the
other jobs too: say so with the numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

TOKEN = "bench-console-token-0123456789"
PROBE_V = 20.0
PROBE_GAP = 0.06
COMMAND_HZ = 50.0


# --- the client processes ------------------------------------------------------------------------
class Frames:
    """State frames received: those made in the counting window (by their ``server_time``,
    so a backlog drained late is not counted as rate) and their lag behind the server."""

    def __init__(self) -> None:
        self.start()

    def start(self) -> None:
        self.t0 = time.monotonic()
        self.n = 0
        self.lags: list[float] = []

    def add(self, frame: str | bytes) -> None:
        if not (isinstance(frame, str) and frame.startswith('{"type":"state"')):
            return
        now = time.monotonic()
        # The field is near the front: read it without parsing the frame (the client's own
        # CPU would otherwise be part of what is measured).
        head = frame[:120]
        i = head.index('"server_time":') + 14
        made = float(head[i:head.index(",", i)])
        if made >= self.t0:
            self.n += 1
            self.lags.append(now - made)

    def result(self) -> dict:
        lags = np.array(self.lags or [np.nan]) * 1e3
        return {"rate": self.n / (time.monotonic() - self.t0), "lag_p50": float(np.median(lags)),
                "lag_p99": float(np.percentile(lags, 99))}


async def _line() -> str:
    return (await asyncio.to_thread(sys.stdin.readline)).strip()


def _say(**event) -> None:
    print(json.dumps(event), flush=True)


async def _watchers(port: int, n: int) -> None:
    """``n`` watchers counting state frames; stdin ``count`` starts the count, ``stop`` ends it."""
    from websockets.asyncio.client import connect

    url = f"ws://127.0.0.1:{port}/ws?token={TOKEN}&role=watch"
    frames = [Frames() for _ in range(n)]
    stop = asyncio.Event()

    async def watch(i: int) -> None:
        async with connect(url, max_size=None) as ws:
            while not stop.is_set():
                try:
                    frames[i].add(await asyncio.wait_for(ws.recv(), 0.5))
                except TimeoutError:
                    continue

    tasks = [asyncio.create_task(watch(i)) for i in range(n)]
    await asyncio.sleep(1.0)
    _say(event="ready")
    assert await _line() == "count"
    for f in frames:
        f.start()
    assert await _line() == "stop"
    results = [f.result() for f in frames]
    stop.set()
    await asyncio.gather(*tasks)
    _say(event="done", clients=results)


async def _operator(port: int, probes: int, seconds: float) -> None:
    """The operator: the latency steps on stdin's ``go``, then commands at 50 Hz for ``seconds``."""
    from websockets.asyncio.client import connect

    url = f"ws://127.0.0.1:{port}/ws?token={TOKEN}&role=operator"
    frames = Frames()
    stop = asyncio.Event()
    async with connect(url, origin=f"http://127.0.0.1:{port}", max_size=None) as op:
        async def read() -> None:
            while not stop.is_set():
                try:
                    frames.add(await asyncio.wait_for(op.recv(), 0.5))
                except TimeoutError:
                    continue

        reader = asyncio.create_task(read())
        _say(event="ready")
        assert await _line() == "go"  # the server's side is recording
        sends = []
        for k in range(probes):
            for v in ((PROBE_V if k % 2 == 0 else -PROBE_V), 0.0):
                t = time.monotonic()
                await op.send(json.dumps({"type": "command", "v": {"y": v}, "seq": len(sends)}))
                sends.append(t)
                await asyncio.sleep(PROBE_GAP)
        _say(event="probed", sends=sends)
        frames.start()
        t0 = time.monotonic()
        _say(event="load")
        n = 0
        while time.monotonic() - t0 < seconds:
            await op.send(json.dumps({"type": "command", "v": {"y": 0.0}, "seq": n}))
            n += 1
            await asyncio.sleep(max(t0 + n / COMMAND_HZ - time.monotonic(), 0.0))
        _say(event="done", commands=n, **frames.result())
        stop.set()
        await reader


class Child:
    """A client process of this file, its JSON events read line by line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, *args], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)

    def expect(self, event: str) -> dict:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"a client process ended before {event!r}")
        message = json.loads(line)
        assert message["event"] == event, message
        return message

    def tell(self, word: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(word + "\n")
        self.proc.stdin.flush()

    def end(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


# --- the server process -------------------------------------------------------------------------
def _model(args):
    import teleprim

    if args.no_model:
        return None
    if args.model is not None:
        return teleprim.load_model(args.model)
    from teleprim.data.synth import synthesize

    data = synthesize(n_demos=4, seed=0)
    print("learning a model from 4 synthetic demos ...", file=sys.stderr, flush=True)
    return teleprim.learn(data.demos, kind="rhythmic")


def _window(session, seconds: float) -> dict[str, float]:
    before, t0 = session.stats(), time.monotonic()
    time.sleep(seconds)
    return _delta(session, before, t0)


def _settle(session, timeout: float = 120.0) -> None:
    """Wait until the loop keeps to the wall clock (a new agent's first steps compile and
    start-phase inference runs; the pacer then catches up): 1 s at 0.99 to 1.01 real time."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if abs(_window(session, 1.0)["rtf"] - 1.0) <= 0.01:
            return
    raise SystemExit("the loop did not keep to the wall clock within 120 s")


def _delta(session, before: dict, t0: float) -> dict[str, float]:
    after, wall = session.stats(), time.monotonic() - t0
    cycles = after["cycles"] - before["cycles"]
    causes = {k: after["overrun_causes"][k] - before["overrun_causes"][k] for k in after["overrun_causes"]}
    return {"rtf": cycles * session.dt / wall, "overruns": (after["overruns"] - before["overruns"]) / max(cycles, 1),
            "cycles": cycles, "wall": wall, "causes": causes}


class Poller:
    """Pairs of (monotonic time, the trial's loop time) from ``session.state()`` while it runs.

    The loop publishes its state every few cycles; the least delay between a cycle's loop
    time and the moment its state is seen here ties the loop's clock to the wall clock
    (the pacer keeps cycle k at its start + k dt): ``offset = min(seen - trial_time)``.
    """

    def __init__(self, session) -> None:
        self.session = session
        self.pairs: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            tau = self.session.state()["trial_time"]
            if tau is not None:
                self.pairs.append((time.monotonic(), tau))
            time.sleep(2e-3)

    def offset(self) -> float:
        """Wall (monotonic) time of the trial's loop time 0."""
        seen, tau = np.array(self.pairs).T
        return float(np.min(seen - tau))

    def __enter__(self) -> Poller:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _changes(record, offset: float, axis: int) -> np.ndarray:
    """Wall times of the cycles at which the operator's commanded velocity on ``axis`` changed."""
    v = record.v_operator[:, axis]
    k = np.flatnonzero(v[1:] != v[:-1]) + 1
    return record.t[k] + offset


def _latencies(sends: list[float], changes: np.ndarray) -> np.ndarray:
    """Each send's delay to the first change after it and before the next send; inf for a
    send without one (it took longer than the gap to the next, or arrived with the next and
    was replaced at once): the percentiles count those as the slowest."""
    ends = [*sends[1:], np.inf]
    out = []
    for t, end in zip(sends, ends, strict=True):
        k = np.searchsorted(changes, t)
        out.append(changes[k] - t if k < len(changes) and changes[k] < end else np.inf)
    return np.array(out)


def _ms(x: float) -> str:
    return f"{x:.2f}" if np.isfinite(x) else f"> {1e3 * PROBE_GAP:.0f}"


def _trial(session, action: str) -> None:
    reply = session.handle({"type": "trial", "action": action})
    assert reply, reply


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the load phase (s)")
    parser.add_argument("--baseline", type=float, default=None, help="length of the no-client phase (s)")
    parser.add_argument("--watchers", type=int, default=20)
    parser.add_argument("--probes", type=int, default=200, help="latency steps (each to a velocity and back)")
    parser.add_argument("--model", type=Path, default=None, help="a model file (default: learn one)")
    parser.add_argument("--no-model", action="store_true", help="human-only: no agent in the loop")
    parser.add_argument("--watchers-client", nargs=2, type=int, metavar=("PORT", "N"), help=argparse.SUPPRESS)
    parser.add_argument("--operator-client", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.watchers_client is not None:
        asyncio.run(_watchers(*args.watchers_client))
        return
    if args.operator_client is not None:
        asyncio.run(_operator(args.operator_client, args.probes, args.seconds))
        return

    from teleprim.data.synth import synth_rig
    from teleprim.interfaces.console.runtime import ConsoleSession
    from teleprim.interfaces.console.server import STATE_HZ, ConsoleServer

    model = _model(args)
    session = ConsoleSession(synth_rig(), model)
    server = ConsoleServer(session, TOKEN, "127.0.0.1", 0)
    children: list[Child] = []
    try:
        session.start()
        server.start()
        mode = "human-only" if model is None else "agent-sync"
        if model is not None:
            session.handle({"type": "mode", "mode": "agent-sync"})
        _settle(session)
        baseline = _window(session, args.baseline if args.baseline is not None else min(10.0, args.seconds / 3))
        watchers = Child("--watchers-client", str(server.port), str(args.watchers))
        children.append(watchers)
        watchers.expect("ready")
        operator = Child("--operator-client", str(server.port), "--probes", str(args.probes),
                         "--seconds", str(args.seconds))
        children.append(operator)
        operator.expect("ready")
        before_trial = session.last_trial
        _trial(session, "start")
        with Poller(session) as poller:
            time.sleep(0.05)
            operator.tell("go")
            probed = operator.expect("probed")
            time.sleep(0.05)
        _trial(session, "stop")
        deadline = time.monotonic() + 10
        while session.last_trial is before_trial and time.monotonic() < deadline:
            time.sleep(0.01)
        record = session.last_trial
        lat = _latencies(probed["sends"], _changes(record, poller.offset(), session.names.index("y"))) * 1e3
        operator.expect("load")
        watchers.tell("count")
        before, t0 = session.stats(), time.monotonic()
        cpu0, ticks0 = time.process_time(), server.console.ticks
        done = operator.expect("done")
        load = _delta(session, before, t0)
        server_cpu = (time.process_time() - cpu0) / load["wall"]
        tick_rate = (server.console.ticks - ticks0) / load["wall"]
        watchers.tell("stop")
        clients = watchers.expect("done")["clients"]
        stats = session.stats()
    finally:
        for child in children:
            child.end()
        server.stop()
        session.close()

    print(f"console bench: {mode}, 1 operator + {args.watchers} watchers (two client processes) over loopback, "
          f"{load['wall']:.1f} s of load (machine shared with other jobs)")
    print(f"{'measure':46s} {'measured':>22s}   target")
    seen = np.isfinite(lat)
    p50, p99 = (float(np.percentile(lat, q, method="higher")) for q in (50, 99))
    print(f"{'input-to-slave latency p50 / p99 (ms)':46s} {_ms(p50):>9s} / {_ms(p99):>8s}   "
          f"p99 <= 5 ms   ({seen.sum()} of {lat.size} steps within {1e3 * PROBE_GAP:.0f} ms)")
    print(f"{'latency max of those (ms)':46s} {lat[seen].max():22.2f}")
    inner = stats.get("command_latency") or {}
    if inner.get("p99") is not None:
        print(f"{'  of it, server receipt to loop p50 / p99 (ms)':46s} {1e3 * inner['p50']:9.2f} / "
              f"{1e3 * inner['p99']:8.2f}   (the session's own measure, last commands)")
    print(f"{'real-time factor, no client':46s} {baseline['rtf']:22.4f}   1.00 +- 0.01")
    print(f"{'overrun cycles, no client':46s} {100 * baseline['overruns']:21.2f}%   <= 1 %")
    print(f"{'real-time factor, 1 operator + watchers':46s} {load['rtf']:22.4f}   1.00 +- 0.01")
    print(f"{'overrun cycles, 1 operator + watchers':46s} {100 * load['overruns']:21.2f}%   <= 1 %")
    for name, phase in (("no client", baseline), ("1 operator + watchers", load)):
        c = phase["causes"]
        print(f"{'  episodes, ' + name:46s} {sum(c.values()):22d}   "
              f"late wake {c['late_wake']}, CPU {c['cpu']}, off the CPU {c['off_cpu']} (only CPU is the loop's)")
    print(f"{'  longest cycle work, CPU time (ms)':46s} {1e3 * stats['max_work_cpu']:22.2f}   "
          f"(period {1e3 * session.dt:g} ms)")
    rates = np.array([c["rate"] for c in clients])
    lag99 = np.array([c["lag_p99"] for c in clients])
    print(f"{'state frames/s made by the server':46s} {tick_rate:22.1f}   (STATE_HZ {STATE_HZ:g})")
    print(f"{'server process CPU (share of one core)':46s} {100 * server_cpu:21.1f}%   (the loop's process apart)")
    print(f"{'state frames/s, operator':46s} {done['rate']:22.1f}   >= 60 Hz")
    print(f"{'state frames/s, watchers min / median':46s} {rates.min():10.1f} / {np.median(rates):9.1f}   "
          ">= 60 Hz")
    print(f"{'state lag behind the server p99 (ms), operator':46s} {done['lag_p99']:22.2f}")
    print(f"{'state lag p99 (ms), watchers median / worst':46s} {np.median(lag99):10.2f} / {lag99.max():9.2f}")
    print(f"{'loop max lateness over the run (ms)':46s} {1e3 * stats['max_lateness']:22.2f}   "
          f"(scheduling: {stats.get('scheduling')})")


if __name__ == "__main__":
    main()
