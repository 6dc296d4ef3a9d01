"""Drive AgentSynchronized from your own control loop.

Run: ``python examples/agent_loop.py [MODEL.json]``

Without a model file, learns one from synthetic demos first (a few seconds). The loop below
is what a real 1 kHz haptic loop does: read the slave's position, let the operator's device
command its axes, ask the agent for the others, merge (Eq. 3) and send. Here the "slave" is
an ideal integrator and the "operator" replays a held-out demo's y axis.
"""

from __future__ import annotations

import sys

import numpy as np

import teleprim
from teleprim.data.synth import synthesize
from teleprim.sharing.agents import merge


def main(model_path: str | None = None) -> None:
    data = synthesize(5, seed=0)
    model = teleprim.load_model(model_path) if model_path else teleprim.learn(data.demos[:4], kind="rhythmic")
    recording = data.demos[4]
    iy = model.dof_index("y")

    agent = teleprim.AgentSynchronized(model, operator_axes=["y"], window=4000, step=2e-4, increment=1e-3,
                                       velocity_limit=250.0)
    gamma = np.zeros(model.n_dofs)
    gamma[iy] = 1.0  # the operator has authority over y, the agent over x and z

    dt = 1e-3
    position = recording.X[0].copy()  # read from the slave
    agent.reset(position)
    t_rec = recording.t - recording.t[0]
    clock = []
    for k in range(int(t_rec[-1] / dt)):
        v_operator = np.zeros(model.n_dofs)
        target_y = np.interp((k + 1) * dt, t_rec, recording.X[:, iy])
        v_operator[iy] = (target_y - position[iy]) / dt  # the master's command on y
        v_agent = agent.step(position, dt)  # zero on y; finite and within the limits
        v_slave = merge(gamma, v_operator, v_agent)
        position = position + v_slave * dt  # send v_slave; read the new position
        clock.append(agent.phase)
    print(f"{len(clock)} steps; clock went from {clock[0]:.2f} to {clock[-1]:.2f} rad "
          f"(cycle wrapped: {np.any(np.diff(clock) < -3)}); final position {np.round(position, 1)}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
