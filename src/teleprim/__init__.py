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

from typing import TYPE_CHECKING

# The names below are imported on first use (PEP 562), so that ``import teleprim.cli`` stays
# cheap: the command installs its signal handlers before numpy, scipy and numba load.
_EXPORTS = {
    "Demo": "teleprim.data.demos",
    "load_demo": "teleprim.data.demos",
    "load_demos": "teleprim.data.demos",
    "TeleprimError": "teleprim.errors",
    "ArgumentError": "teleprim.errors",
    "InputFileError": "teleprim.errors",
    "ModelFileError": "teleprim.errors",
    "OutputError": "teleprim.errors",
    "learn": "teleprim.learning.learn",
    "Primitive": "teleprim.learning.model",
    "load_model": "teleprim.learning.model",
    "Rollout": "teleprim.learning.reproduce",
    "GMM": "teleprim.numerics.gmm",
    "AgentSynchronized": "teleprim.sharing.agents",
    "HumanSynchronized": "teleprim.sharing.agents",
    "merge": "teleprim.sharing.agents",
}

if TYPE_CHECKING:  # pragma: no cover
    from teleprim.data.demos import Demo, load_demo, load_demos
    from teleprim.errors import ArgumentError, InputFileError, ModelFileError, OutputError, TeleprimError
    from teleprim.learning.learn import learn
    from teleprim.learning.model import Primitive, load_model
    from teleprim.learning.reproduce import Rollout
    from teleprim.numerics.gmm import GMM
    from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized, merge


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'teleprim' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


__version__ = "0.1.0"

__all__ = [
    "GMM",
    "AgentSynchronized",
    "ArgumentError",
    "Demo",
    "HumanSynchronized",
    "InputFileError",
    "ModelFileError",
    "OutputError",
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
