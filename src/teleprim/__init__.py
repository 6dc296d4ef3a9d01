"""teleprim: motion primitives from asynchronous teleoperated demonstrations.

The reference implementation of Pervez, Latifee, Ryu and Lee, "Motion encoding with
asynchronous trajectories of repetitive teleoperation tasks and its extension to
human-agent shared teleoperation".

Public API::

    demos = teleprim.load_demos(["demo_00.csv", "demo_01.csv"])
    model = teleprim.learn(demos, kind="rhythmic")
    model.save("model.json")
    traj = teleprim.load_model("model.json").reproduce()
    agent = teleprim.AgentSynchronized(model, operator_axes=["y"])   # agent.reset / step / phase
"""

from teleprim.data.demos import Demo, load_demo, load_demos
from teleprim.errors import TeleprimError
from teleprim.learning.learn import learn
from teleprim.learning.model import Primitive, load_model
from teleprim.learning.reproduce import Rollout
from teleprim.numerics.gmm import GMM
from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized, merge

__version__ = "0.1.0"

__all__ = [
    "GMM",
    "AgentSynchronized",
    "Demo",
    "HumanSynchronized",
    "Primitive",
    "Rollout",
    "TeleprimError",
    "__version__",
    "learn",
    "load_demo",
    "load_demos",
    "load_model",
    "merge",
]
