"""The agent-synchronized clock's named settings: the ``--clock`` choices.

An agent-synchronized agent estimates its clock from the operator's axes. Which estimator
does so is a setting of that agent (:class:`~teleprim.sharing.agents.AgentSynchronized`'s
clock options); this registry names the two a user chooses between:

``filter``
    The project's default (:attr:`AgentSynchronized.CLOCK_DEFAULTS`): the (progress, pace)
    filter, with the agent's clock leading it over the still stretches of the operator's axes
    (docs/held_out_clock.md).
``window``
    Table 1 as the paper gives it: every cycle the best sample of the model's phase in a
    window of N samples around the predicted clock; what reproduces the paper's Figs. 9-13.
"""

from __future__ import annotations

from collections.abc import Callable

from teleprim.errors import ArgumentError
from teleprim.sharing.agents import AgentSynchronized


def _default() -> dict:
    return dict(AgentSynchronized.CLOCK_DEFAULTS)


def _table1_window() -> dict:
    # Every key the agent's default sets, set back to Table 1's (the estimator's own default).
    return {"estimator": "window", "lead": None, "start_noise": 0.0}


#: The clock settings by name (the CLI's ``--clock`` choices, the default first): each gives
#: the agent-synchronized agent's clock options.
CLOCKS: dict[str, Callable[[], dict]] = {"filter": _default, "window": _table1_window}

#: The clock an agent-synchronized agent runs when none is named.
DEFAULT_CLOCK = "filter"

#: The clock's options in a loop paced to the wall clock (the console's, serve's): the
#: filter's update spread over the cycles until the next, so that no cycle carries a whole
#: update (its estimate arrives one period later, the same bits; the window search ignores it).
REAL_TIME: dict = {"filter_options": {"spread_update": True}}


def clock_options(name: str) -> dict:
    """The agent-synchronized agent's clock options of a setting in :data:`CLOCKS`.

    Parameters
    ----------
    name : str

    Returns
    -------
    dict
        Keyword arguments of :class:`~teleprim.sharing.agents.AgentSynchronized`.
    """
    if not isinstance(name, str) or name not in CLOCKS:
        raise ArgumentError(f"clock must be one of {', '.join(CLOCKS)}, got {name!r}", parameter="clock")
    return CLOCKS[name]()
