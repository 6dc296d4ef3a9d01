"""teleprim: motion primitives from asynchronous teleoperated demonstrations.

The reference implementation of Pervez, Latifee, Ryu and Lee, "Motion encoding with
asynchronous trajectories of repetitive teleoperation tasks and its extension to
human-agent shared teleoperation".

Public API::

    demos = teleprim.load_demos(["demo_00.csv", "demo_01.csv"])
    model = teleprim.learn(demos, kind="rhythmic")
    model.save("model.json")
    traj = teleprim.load_model("model.json").reproduce()
"""

from teleprim.data.demos import Demo, load_demo, load_demos
from teleprim.errors import TeleprimError
from teleprim.learning.learn import learn
from teleprim.learning.model import Primitive, load_model
from teleprim.learning.reproduce import Rollout
from teleprim.numerics.gmm import GMM

__version__ = "0.1.0"

__all__ = [
    "GMM",
    "Demo",
    "Primitive",
    "Rollout",
    "TeleprimError",
    "learn",
    "load_demo",
    "load_demos",
    "load_model",
    "__version__",
]
