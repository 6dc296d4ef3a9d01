"""``teleprim serve --ros2``'s refusals, as a robot and a master see them over DDS.

``teleprim serve`` runs as its own process; this test process is the robot (it publishes
the pose) and the master (the operator's twist), reads the commands and the status. Human-only
mode at 25 Hz, so that every command is the operator's twist, clipped: what changes it is
the safety. And the command line's one-line errors.
"""

from __future__ import annotations

import math
import signal
import threading
import time

import numpy as np
import pytest
from cyclonedds.core import Policy, Qos
from ros2_procs import Processes, StatusWatch, new_domain, teleprim_cmd, use_loopback_here

from teleprim import cli
from teleprim.interfaces.ros2 import messages as m
from teleprim.interfaces.ros2 import qos
from teleprim.sharing.clocks import REAL_TIME

#: Slow enough that this process's 100 Hz thread (on a loaded 2-core machine) keeps the pose
#: fresh: 2 cycles are 80 ms.
RATE = 25.0
WORKSPACE = "-0.1,-0.1,-0.1,0.1,0.05,0.1"  # metres; the model's y face at +50 mm


class Peer:
    """The robot and the master, from this process: one thread owns the DDS node, writes the
    pose and the twist at 100 Hz, sends what the test queues and takes the commands and the
    status."""

    def __init__(self, domain: int) -> None:
        from teleprim.interfaces.ros2.node import Ros2Node

        node = Ros2Node(domain)
        self.pose_w = node.writer("/teleprim/slave_pose", m.PoseStamped_, qos.SENSOR_DATA)
        self.op_w = node.writer("/teleprim/operator_twist", m.TwistStamped_, qos.SERVO)
        self.estop_w = node.writer("/teleprim/estop", m.Bool_, qos.EVENTS)
        self.reset_w = node.writer("/teleprim/reset", m.Empty_, qos.EVENTS)
        self.commands: list[tuple[float, tuple[float, float, float]]] = []
        self._lock = threading.Lock()
        self._commands = node.subscribe("/teleprim/slave_twist", m.TwistStamped_,
                                        qos.SERVO + Qos(Policy.History.KeepLast(64)), self._on_command)
        self.status = StatusWatch(node)
        self.pose: np.ndarray | None = None
        self.op: np.ndarray | None = None
        self._outbox: list[tuple[object, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_command(self, msg, received):
        with self._lock:
            self.commands.append((time.monotonic(), m.linear(msg)))

    def send(self, writer, msg) -> None:
        with self._lock:
            self._outbox.append((writer, msg))

    def _run(self):
        while not self._stop.is_set():
            now = m.stamp(time.time())
            if self.pose is not None:
                self.pose_w.write(m.pose_stamped(self.pose, now, "base_link"))
            if self.op is not None:
                self.op_w.write(m.twist_stamped(self.op, now, "base_link"))
            with self._lock:
                outbox, self._outbox = self._outbox, []
            for writer, msg in outbox:
                writer.write(msg)
            self._commands.poll()
            self.status.poll()
            time.sleep(0.01)

    def since(self, t0: float) -> np.ndarray:
        with self._lock:
            return np.array([v for t, v in self.commands if t > t0]).reshape(-1, 3)

    def settled(self, settle: float = 0.3, window: float = 0.6) -> np.ndarray:
        """The commands of ``window`` seconds that begin ``settle`` seconds from now, shape (n, 3)."""
        time.sleep(settle)
        t = time.monotonic()
        time.sleep(window)
        return self.since(t)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)


def assert_settled(commands: np.ndarray, expected) -> None:
    """The commands of a settled window are the expected one, but for zero twists (a stop
    for a pose that a stalled process delivered late: correct, and seen at load 15 on 2
    cores); most must be the expected one, and nothing else may appear."""
    expected = np.asarray(expected, float)
    hit = np.all(np.isclose(commands, expected), axis=1)
    stop = ~np.any(commands, axis=1)
    assert len(commands) >= 5 and np.all(hit | stop), commands[~(hit | stop)][:5]
    assert hit.mean() >= 0.8, f"{hit.sum()} of {len(commands)} commands were {expected.tolist()}"


@pytest.fixture
def procs(tmp_path):
    p = Processes(tmp_path)
    yield p
    p.close()


def test_serve_refuses_what_a_robot_must_not_get(procs, tmp_path, rhythmic):
    use_loopback_here()
    domain = new_domain()
    rhythmic.save(tmp_path / "model.json")
    peer = Peer(domain)
    try:
        serve = procs.start(teleprim_cmd("serve", str(tmp_path / "model.json"), "--ros2", "--mode", "human-only",
                                         "--units", "mm", "--rate", str(RATE), "--domain-id", str(domain),
                                         "--workspace", WORKSPACE), "serve")
        status = peer.status.wait_for(lambda s: True, timeout=60)
        assert status["started"] is False and status["faults"] == ["no_pose"]
        assert status["drivers"] == {"x": "operator", "y": "operator", "z": "operator"}

        # Nothing before the first pose, whatever the operator sends.
        peer.op = np.array([0.0, 0.02, 0.0])
        time.sleep(1.0)
        assert len(peer.since(0.0)) == 0

        # A pose: the operator's twist goes out (m/s in, m/s out, through the model's mm).
        peer.pose = np.zeros(3)
        peer.status.wait_for(lambda s: s["started"], timeout=10)
        cmds = peer.settled()
        assert_settled(cmds, [0.0, 0.02, 0.0])

        # A stale pose: zero twist within 2 cycles (+ delivery), named in the status.
        peer.pose = None
        t_stop = time.monotonic()
        peer.status.wait_for(lambda s: "pose_stale" in s["faults"], timeout=5)
        time.sleep(0.5)
        after = peer.since(t_stop + 2 / RATE + 0.05)
        assert len(after) >= 5 and not np.any(after), after[:5]
        peer.pose = np.zeros(3)
        peer.status.wait_for(lambda s: not s["faults"], timeout=5)
        assert_settled(peer.settled(), [0.0, 0.02, 0.0])

        # The e-stop halts until a reset; "false" is no reset.
        peer.send(peer.estop_w, m.Bool_(True))
        peer.status.wait_for(lambda s: s["estop"] and "estop" in s["faults"], timeout=5)
        time.sleep(0.2)
        t = time.monotonic()
        peer.send(peer.estop_w, m.Bool_(False))
        time.sleep(0.5)
        halted = peer.since(t)
        assert len(halted) >= 5 and not np.any(halted)
        assert peer.status.latest["estop"] is True
        peer.send(peer.reset_w, m.Empty_())
        peer.status.wait_for(lambda s: not s["estop"] and not s["faults"], timeout=5)
        assert_settled(peer.settled(), [0.0, 0.02, 0.0])

        # The workspace: a step out through the y face is zeroed on y; back in is not.
        peer.pose = np.array([0.0, 0.0499, 0.0])
        peer.op = np.array([0.01, 0.02, 0.0])
        assert_settled(peer.settled(), [0.01, 0.0, 0.0])
        peer.op = np.array([0.01, -0.02, 0.0])
        assert_settled(peer.settled(), [0.01, -0.02, 0.0])
        assert peer.status.latest["counters"]["workspace_clips"] >= 5

        # Malformed input: NaN twists and poses are refused, counted, never sent on.
        peer.op = np.array([math.nan, 0.02, 0.0])
        peer.status.wait_for(lambda s: s["counters"]["operator_rejected"] > 5, timeout=5)
        peer.op = np.array([0.0, -0.02, 0.0])
        peer.pose = np.array([math.inf, 0.0, 0.0])
        peer.status.wait_for(lambda s: s["counters"]["poses_rejected"] > 5 and "pose_stale" in s["faults"],
                             timeout=5)
        peer.pose = np.zeros(3)
        assert_settled(peer.settled(), [0.0, -0.02, 0.0])
        assert np.all(np.isfinite(peer.since(0.0)))

        # The operator gone: zero within 100 ms (+ delivery).
        peer.op = None
        t_gone = time.monotonic()
        peer.status.wait_for(lambda s: "operator_stale" in s["faults"], timeout=5)
        time.sleep(0.5)
        after = peer.since(t_gone + 0.1 + 2 / RATE + 0.05)
        assert len(after) >= 5 and not np.any(after)

        # Velocity limit: a twist beyond 0.25 m/s goes out at 0.25 m/s.
        peer.op = np.array([0.0, -3.0, 0.0])
        assert_settled(peer.settled(), [0.0, -0.25, 0.0])

        # Stopped (SIGTERM): a last zero twist, the CLI's interrupt status.
        peer.op = np.array([0.0, -0.02, 0.0])
        assert_settled(peer.settled(), [0.0, -0.02, 0.0])
        procs.kill(serve, signal.SIGTERM)
        assert serve.wait(timeout=20) == 143, procs.log(serve)
        time.sleep(0.2)
        assert not np.any(peer.commands[-1][1])
    finally:
        peer.close()


@pytest.mark.parametrize("args,message", [
    ([], "serve needs a transport: --ros2"),
    (["--ros2"], "say --units m or mm"),
    (["--ros2", "--units", "mm", "--workspace", "0,0,0,1,1"], "--workspace must be 6"),
    (["--ros2", "--units", "mm", "--workspace", "0,0,0,-1,1,1"], "X0 < X1"),
    (["--ros2", "--units", "mm", "--operator-axes", "w"], "operator axes"),
    (["--ros2", "--units", "mm", "--rate", "5"], "--rate must be in [10, 2000]"),
    (["--ros2", "--units", "mm", "--pose-topic", "pose"], "absolute ROS 2 name"),
    (["--ros2", "--units", "mm", "--command-topic", "/teleprim/status"], "topics must differ"),
    (["--ros2", "--units", "mm", "--velocity-limit", "nan"], "--velocity-limit"),
    (["--ros2", "--units", "mm", "--rig", "missing.json"], "missing.json"),
])
def test_bad_options_are_one_line_exit_2(tmp_path, rhythmic, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    rhythmic.save(tmp_path / "model.json")
    status = cli.main(["serve", "model.json", "--loopback", "--duration", "0.1", *args])
    err = capsys.readouterr().err
    assert status == 2 and message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err


def test_the_rigs_workspace_box(synth1):
    from teleprim.task.workspace import Workspace

    box = Workspace.from_rig(synth1.rig, ("x", "y", "z"))
    # Holes at x = +-40, z = +-30 (mm): widened by half the 80 mm extent; y from the bottoms
    # (25 mm deep) up to the plate plus extent and margin.
    assert box.lo.tolist() == [-80.0, -25.0, -70.0] and box.hi.tolist() == [80.0, 120.0, 70.0]
    v = np.array([100.0, -100.0, 100.0])
    assert box.clip(np.array([79.95, -24.95, 0.0]), v, 0.002).tolist() == [0.0, 0.0, 100.0]
    assert box.clip(np.array([90.0, 0.0, 0.0]), -v, 0.002).tolist() == [-100.0, 100.0, -100.0]  # back in


def test_serve_with_a_rig_starts_its_agent_with_the_rigs_bores(synth1, rhythmic):
    """``--rig`` gives the agent-synchronized agent the rig's bores, as a simulated session
    does (docs/held_out_clock.md section 18); without it, none; a non-rig is refused."""
    pytest.importorskip("cyclonedds")
    from ros2_procs import new_domain, use_loopback_here

    from teleprim.errors import ArgumentError
    from teleprim.interfaces.ros2.serve import Ros2Server, ServeOptions

    with pytest.raises(ArgumentError, match="bores must be a Rig"):
        ServeOptions(bores={"holes": [[0.0, 0.0]]})
    use_loopback_here()
    start = np.array(rhythmic.start, float)
    for bores in (synth1.rig, None):
        server = Ros2Server(rhythmic, ServeOptions(domain_id=new_domain(), bores=bores))
        try:
            agent = server.controller.start_request(start).build(rhythmic)
            assert agent.bores is bores
            assert (agent.settings()["bores"] is None) == (bores is None)
        finally:
            server.close()


def test_the_cli_passes_its_rig_as_the_bores(tmp_path, synth1, rhythmic, monkeypatch):
    pytest.importorskip("cyclonedds")
    import teleprim.interfaces.ros2.serve as serve_module

    seen = []

    class Captured:
        def __init__(self, model, options):
            seen.append(options)

        def run(self, duration):
            return {"counters": {k: 0 for k in ("cycles", "published", "zero_commands", "poses", "operator",
                                                "overruns")}}

    monkeypatch.setattr(serve_module, "Ros2Server", Captured)
    monkeypatch.chdir(tmp_path)
    rhythmic.save(tmp_path / "model.json")
    synth1.rig.save(tmp_path / "rig.json")
    for extra in (["--rig", "rig.json"], []):
        assert cli.main(["serve", "model.json", "--ros2", "--units", "mm", "--loopback", "--duration", "0.1",
                         *extra]) == 0
    assert seen[0].bores == synth1.rig and seen[0].workspace is not None
    assert seen[1].bores is None and seen[1].workspace is None


def test_the_agents_time_follows_the_poses_stamps_in_whole_periods():
    from teleprim.interfaces.ros2.serve import PoseClock

    P = 0.002
    clock = PoseClock(P)
    rng = np.random.default_rng(0)
    # A robot at the rate, each stamp jittered by up to 0.45 periods: one period per pose.
    stamps = 100.0 + np.arange(500) * P + rng.uniform(0.0, 0.45, 500) * P
    assert [clock.advance(t) for t in stamps] == [1] * 500
    # A pose lost: the next advances two; then one again.
    t = 100.0 + 500 * P
    assert clock.advance(t + P) == 2 and clock.advance(t + 2 * P) == 1
    # A robot at twice the rate: every other pose advances one; the agent keeps to the stamps
    # (its time within half a period behind and 1.5 ahead of them).
    t0, total = t + 2 * P, 0
    for i in range(1, 1001):
        total += clock.advance(t0 + i * P / 2)
        assert -0.5 * P - 1e-12 <= clock.time - (t0 + i * P / 2) <= 1.5 * P + 1e-12
    assert abs(total - 500) <= 1
    # A jump (a robot restarted): re-anchored there, one period; then on from it.
    assert clock.advance(t0 + 10.0) == 1 and clock.advance(t0 + 10.0 + P) == 1
    assert clock.advance(t0 - 5.0) == 1  # backwards too
    clock.reset()
    assert clock.advance(math.nan) == 1 and clock.advance(3.0) == 1 and clock.advance(3.0 + P) == 1


@pytest.mark.parametrize("module,args,message", [
    ("kinematic_robot", ["--start", "1,2"], "--start must be 3 comma-separated finite numbers"),
    ("replay_master", ["missing.csv"], "missing.csv"),
    ("replay_master", ["op.csv", "--axes", "w"], "--axes 'w' must name axes"),
])
def test_the_helpers_refuse_bad_options_in_one_line(tmp_path, synth1, module, args, message):
    import subprocess
    import sys

    from teleprim import io as tio

    demo = synth1.demos[4]
    tio.write_csv(tmp_path / "op.csv", ["t", *demo.names], [demo.t, *demo.X.T])
    run = subprocess.run([sys.executable, "-m", f"teleprim.interfaces.ros2.{module}", *args, "--loopback"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and message in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr


def test_the_robot_and_the_master_are_the_loops_roles():
    from teleprim.interfaces.live import HeldCommand
    from teleprim.interfaces.ros2.node import PoseInput, Ros2Operator, Ros2Slave, StalePose, TwistInput
    from teleprim.sharing.roles import Operator, Slave

    class Writer:
        def __init__(self):
            self.sent = []

        def write(self, msg):
            self.sent.append(msg)

    now = [0.0]
    pose, twist = PoseInput(1000.0, 0.004, lambda: now[0]), TwistInput(1000.0, 0.1, lambda: now[0])
    slave, operator = Ros2Slave(pose, Writer(), 1000.0, "base_link", 250.0), Ros2Operator(twist)
    assert isinstance(pose.held, HeldCommand)
    with pytest.raises(StalePose):
        slave.position  # noqa: B018 - no pose yet
    pose.on_message(m.pose_stamped([0.01, 0.02, 0.03], m.stamp(5.0), "base_link"), 0.0)
    assert isinstance(slave, Slave) and isinstance(operator, Operator)
    assert slave.position.tolist() == pytest.approx([10.0, 20.0, 30.0])  # mm
    twist.on_message(m.twist_stamped([0.0, 0.05, 0.0], m.stamp(5.0), "base_link"), 0.0)
    assert operator.command(0.0, slave.position).tolist() == pytest.approx([0.0, 50.0, 0.0])
    slave.step([0.0, 300.0, math.nan])  # non-finite: zero; else clipped to 250 mm/s, sent in m/s
    slave.step([0.0, 300.0, -10.0])
    assert [m.linear(msg) for msg in slave.writer.sent] == [(0.0, 0.0, 0.0), (0.0, 0.25, -0.01)]
    assert slave.writer.sent[1].header.stamp == m.stamp(5.0)  # the pose it answers
    now[0] = 0.005
    with pytest.raises(StalePose):
        slave.position  # noqa: B018 - older than its timeout
    now[0] = 0.2
    assert operator.command(0.2, np.zeros(3)).tolist() == [0.0, 0.0, 0.0]


def test_the_agents_start_is_built_off_the_loop_and_switched_to_between_two_cycles(rhythmic):
    """serve's first pose starts the agent-synchronized agent (its start-phase inference, a
    few hundred ms) in the starter's worker process: no cycle waits for it; meanwhile the
    agent's axes get zero; after the switch the commands are, to the bit, those of a
    controller configured directly (its clock started at the first pose, at rest where the
    robot is at the switch)."""
    from teleprim.interfaces.ros2.serve import Ros2Server, ServeOptions
    from teleprim.sharing.controller import SharedController

    use_loopback_here()
    options = ServeOptions(mode="agent-sync", operator_axes=("y",), domain_id=new_domain())
    server = Ros2Server(rhythmic, options)
    dt = options.period
    positions, steps, pend, took = [], [], [], []
    still = m.twist_stamped([0.0, 0.0, 0.0], m.stamp(0.0), "base_link")
    x = np.array(rhythmic.start, float) + [2.0, 0.0, -1.0]  # mm, near the start
    try:
        server.warm_up()
        after = 0  # cycles on the new agent
        deadline = time.monotonic() + 120
        while after < 300:
            now = server.node.clock()
            server.pose.on_message(m.pose_stamped((x / 1000.0).tolist(), m.stamp(now), "base_link"), now)
            server.twist.on_message(still, now)
            position = server.pose.held.get(now)
            t0 = time.perf_counter()
            step = server.cycle(now)
            took.append(time.perf_counter() - t0)
            positions.append(position)
            steps.append(step)
            pend.append(server.controller.pending)
            after += not pend[-1]
            x = x + step.velocity * dt  # a kinematic robot
            time.sleep(dt)
            assert time.monotonic() < deadline, "the agent never started"
    finally:
        server.close()
    waiting = [i for i, p in enumerate(pend) if p]
    assert waiting == list(range(len(waiting))) and len(waiting) > 0  # from the first pose
    # Off the loop: the cycles went on while the start was built (75-350 ms, which inline took
    # one cycle), not a bound on a cycle's wall time, which a loaded machine can stretch.
    assert len(waiting) >= 10, (len(waiting), max(took))
    assert not any(np.any(steps[i].v_agent) or np.any(steps[i].velocity) for i in waiting)
    first = len(waiting)  # the first cycle on the new agent
    direct = SharedController(rhythmic, "agent-sync", ("y",), velocity_limit=options.velocity_limit,
                              clock_settings=REAL_TIME,
                              tracking_threshold=options.threshold)
    direct.reset(positions[0])
    direct.resume(positions[first])
    for i in range(first, len(steps)):
        want = direct.step(positions[i], np.zeros(3), dt)
        assert want.s == steps[i].s and np.array_equal(want.v_agent, steps[i].v_agent), i
    assert np.any(steps[-1].v_agent)
