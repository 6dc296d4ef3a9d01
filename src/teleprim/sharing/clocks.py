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

import inspect
import json
import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from teleprim.errors import ArgumentError
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.phase_filter import PhaseFilter


def _default() -> dict:
    return dict(AgentSynchronized.CLOCK_DEFAULTS)


def _table1_window() -> dict:
    # Every key the agent's default sets, set back to Table 1's (the estimator's own default).
    return {"estimator": "window", "lead": None, "lead_pace": 4.0, "lead_descent": None, "start_noise": 0.0}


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


def _keywords(cls: type, skip: int) -> tuple[str, ...]:
    """The parameters of constructing ``cls`` after its first ``skip`` (model, dofs)."""
    return tuple(list(inspect.signature(cls).parameters)[skip:])


#: The clock estimator's keyword arguments a user may set over a named setting
#: (:class:`~teleprim.sharing.clock.ClockEstimator`'s; the window's N is ``window``).
CLOCK_KEYS = _keywords(ClockEstimator, 2)
#: The keys of ``filter_options`` (:class:`~teleprim.sharing.phase_filter.PhaseFilter`'s).
FILTER_KEYS = _keywords(PhaseFilter, 2)


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


def check_clock_settings(settings: Mapping[str, Any] | None) -> dict[str, Any]:
    """Clock settings over a named setting, checked by name (the estimator checks the values).

    Parameters
    ----------
    settings : mapping or None
        Keys of :data:`CLOCK_KEYS`; ``filter_options`` a mapping with keys of
        :data:`FILTER_KEYS`. Values JSON's (numbers, booleans, strings, lists, null), finite.

    Returns
    -------
    dict
        A copy (JSON-ready: study tasks carry it to worker processes and into study.json).
    """
    if settings is None:
        return {}
    if not isinstance(settings, Mapping):
        raise ArgumentError(f"clock settings must be a mapping, got {type(settings).__name__}", "clock_settings")
    out: dict[str, Any] = {}
    for key, value in settings.items():
        if key not in CLOCK_KEYS:
            raise ArgumentError(f"unknown clock setting {key!r}; the clock's settings are {', '.join(CLOCK_KEYS)}",
                                "clock_settings")
        if key == "filter_options" and value is not None:
            if not isinstance(value, Mapping):
                raise ArgumentError(f"clock setting filter_options must be an object, got {value!r}",
                                    "clock_settings")
            bad = [k for k in value if k not in FILTER_KEYS]
            if bad:
                raise ArgumentError(f"unknown filter option {bad[0]!r}; the filter's options are "
                                    f"{', '.join(FILTER_KEYS)}", "clock_settings")
            value = dict(value)
        if not _finite(value):
            raise ArgumentError(f"clock setting {key} must be finite, got {value!r}", "clock_settings")
        out[key] = value
    return out


def parse_clock_settings(pairs: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (the CLI's ``--clock-option``) as checked clock settings.

    ``VALUE`` is JSON (``lead=0.3``, ``lead=null``, ``filter_options={"bins": 800}``); a bare word
    that is not JSON is a string (``estimator=window``).
    """
    settings: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise ArgumentError(f"--clock-option must be KEY=VALUE, got {pair!r}", "clock_option")
        try:
            value = json.loads(text)
        except ValueError:
            if not text.strip() or not text.strip().isidentifier():
                raise ArgumentError(f"--clock-option {key.strip()}: {text!r} is not a JSON value",
                                    "clock_option") from None
            value = text.strip()
        settings[key.strip()] = value
    return check_clock_settings(settings)


def real_time(settings: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Checked clock ``settings`` for a loop paced to the wall clock: :data:`REAL_TIME`'s
    filter options over the given ones (the console's, serve's)."""
    checked = check_clock_settings(settings)
    return {**checked, "filter_options": {**(checked.get("filter_options") or {}), **REAL_TIME["filter_options"]}}


def check_clock_values(model, operator_axes: Iterable[str], clock: str | None,
                       settings: Mapping[str, Any] | None) -> dict[str, Any]:
    """``settings`` checked by name, then by value: the agent-synchronized agent is built once
    on ``model`` with them (a bad value fails here, not inside a loop or a worker).

    Returns
    -------
    dict
        The checked settings (:func:`check_clock_settings`).
    """
    from teleprim.sharing.loop import MODES

    checked = check_clock_settings(settings)
    if checked:  # no settings: the named clock's, checked by its name
        mode = MODES["agent-sync"]
        axes = mode.operator_axes(tuple(model.names), tuple(operator_axes)) or tuple(model.names[:1])
        mode.agent(model, axes, mode.agent_options(clock=clock, clock_settings=checked))
    return checked
