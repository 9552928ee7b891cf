"""Registries of named choices (backends, allocations, temporal templates, ...).

A :class:`Registry` maps a name, as a user writes it in a scenario or on the command
line, to the object it selects. Each named choice is registered once, where it is
defined; the configuration loader, the CLI choices, the factories and the reports read
the registry, so a new choice is one entry. An entry may be lazy (``"module:attribute"``),
so that optional dependencies (MuJoCo) are imported only when chosen.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from typing import Generic, TypeVar

from payloadstl.errors import PayloadSTLError

T = TypeVar("T")


class UnknownChoice(PayloadSTLError):
    """A name that is not in a registry (the message lists the registered names)."""


class Registry(Generic[T]):
    """Named entries of one kind.

    Parameters
    ----------
    kind : str
        What the entries are, for messages ("backend", "allocation", ...).
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, T | str] = {}
        self._docs: dict[str, str] = {}

    def register(self, name: str, entry: T | str, doc: str = "") -> None:
        """Add ``entry`` under ``name``; a string ``"module:attribute"`` is imported on first use."""
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = entry
        self._docs[name] = doc

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order."""
        return tuple(self._entries)

    def doc(self, name: str) -> str:
        """One-line description of an entry."""
        return self._docs[name]

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def describe(self) -> str:
        """``'a', 'b' or 'c'`` for messages."""
        quoted = [repr(n) for n in self._entries]
        return quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " or " + quoted[-1]

    def get(self, name: str) -> T:
        """The entry named ``name``; raises :class:`UnknownChoice` listing the names."""
        try:
            entry = self._entries[name]
        except (KeyError, TypeError):
            raise UnknownChoice(f"unknown {self.kind} {name!r} (one of {self.describe()})") from None
        if isinstance(entry, str):
            module, _, attr = entry.partition(":")
            loaded: T = getattr(importlib.import_module(module), attr)
            self._entries[name] = loaded
            return loaded
        return entry
