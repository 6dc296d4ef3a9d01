"""Names of a library registry, read when first needed.

The library owns its lists of kinds, methods, modes and operators (constants and registries
in the modules that implement them). A module low in the layers, or one that must import
cheaply (the command line builds its options before numpy, numba and MuJoCo load), offers
them as choices through :class:`LazyNames` without importing their module.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import overload


class LazyNames(Sequence[str]):
    """The names a constant (a tuple of strings) or a registry (a mapping keyed by them)
    holds, imported on first use and then kept.

    Parameters
    ----------
    module, attribute : str
        Where the names are (``teleprim.sharing.loop``, ``MODES``).
    """

    def __init__(self, module: str, attribute: str) -> None:
        self.where = (module, attribute)
        self._names: tuple[str, ...] | None = None

    def names(self) -> tuple[str, ...]:
        """The names, in the registry's order."""
        if self._names is None:
            self._names = tuple(getattr(importlib.import_module(self.where[0]), self.where[1]))
        return self._names

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[str]: ...
    def __getitem__(self, i: int | slice) -> str | Sequence[str]:
        return self.names()[i]

    def __len__(self) -> int:
        return len(self.names())

    def __contains__(self, value: object) -> bool:
        return value in self.names()
