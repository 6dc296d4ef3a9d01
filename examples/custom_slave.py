"""Run the shared-control loop with your own slave and operator.

Run: ``python examples/custom_slave.py``

``run_session`` talks to the slave and the operator only through the protocols of
:mod:`teleprim.sharing.roles`. A robot over ROS 2 or a person at a browser is one class like
these two plus one registry line; here the slave is an ideal integrator and the operator
holds the y axis on a held-out demo's (a few seconds: learns a model first).
"""

from __future__ import annotations

import numpy as np

import teleprim
from teleprim.data.synth import synthesize
from teleprim.sharing.roles import SlaveEvents
from teleprim.sim.registry import SLAVES
from teleprim.sim.session import run_session


class IntegratorSlave:
    """Position = integral of the commanded velocity (what a perfect velocity servo does)."""

    def __init__(self, rig, names, start, dt, velocity_limit):
        self.x, self.dt, self.limit = np.array(start, dtype=float), dt, velocity_limit

    @property
    def position(self) -> np.ndarray:
        return self.x.copy()

    @property
    def contact_force(self) -> float:
        return 0.0  # a real robot: the force sensor's reading

    def step(self, velocity, dt=None) -> None:
        self.x = self.x + np.clip(velocity, -self.limit, self.limit) * (dt or self.dt)

    @property
    def events(self) -> SlaveEvents:
        return SlaveEvents(holes_inserted=(), missed_holes=(), collisions=0, contact_steps=0,
                           max_contact_force=0.0, insert_times=())


class TrackingOperator:
    """Drives y toward a recording's y; done at the recording's end."""

    def __init__(self, recording, gain: float = 50.0):
        self.t, self.y, self.gain = recording.t - recording.t[0], recording.X[:, 1], gain
        self.duration = float(self.t[-1])  # optional: the session's length follows it
        self.start = recording.X[0].copy()  # optional: where the slave starts

    def reset(self, position, context=None) -> None:
        pass

    def command(self, t, position, force=0.0):
        v = np.zeros(len(position))
        v[1] = self.gain * (np.interp(t, self.t, self.y) - position[1])
        return v

    def done(self, t) -> bool:
        return t >= self.duration


def main() -> None:
    data = synthesize(5, seed=0)
    model = teleprim.learn(data.demos[:4], kind="rhythmic")
    SLAVES["integrator"] = IntegratorSlave  # the one registry line
    run = run_session(model, "agent-sync", data.rig, TrackingOperator(data.demos[4]), ("y",), slave="integrator")
    clock = run.metrics()["clock"]
    print(f"{run.t.size} cycles; the agent's clock ran at {clock['relative_slope']:.2f}x the learned pace; "
          f"final position {np.round(run.X[-1], 1)}")


if __name__ == "__main__":
    main()
