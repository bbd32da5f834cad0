"""One registry per swappable kind (bodies, tasks, senses, encoders, groupings, reward terms).

Each entry is a plain Python object registered under a name; the matching Hydra
option lives in one YAML file of the same name in the config group.  Tests
iterate the registries so that a new entry is tested the day it is added.
"""
from __future__ import annotations

from typing import Any, Callable, Generic, Iterator, TypeVar

T = TypeVar("T")


class UnknownOptionError(ValueError):
    """An unknown name was asked of a registry; the message lists the valid choices."""


class Registry(Generic[T]):
    """A name -> object mapping with a clear error for unknown names."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str, obj: T | None = None) -> Any:
        """Register ``obj`` under ``name``; usable as a decorator when ``obj`` is omitted."""

        def _add(o: T) -> T:
            if name in self._entries:
                raise KeyError(f"{self.kind} {name!r} is already registered")
            self._entries[name] = o
            return o

        if obj is None:
            return _add
        return _add(obj)

    def get(self, name: str) -> T:
        try:
            return self._entries[name]
        except KeyError:
            raise UnknownOptionError(
                f"unknown {self.kind} {name!r}; valid choices: {', '.join(sorted(self._entries))}"
            ) from None

    def names(self) -> list[str]:
        return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {self.names()})"


def cli_error(message: str, code: int = 2) -> "NoReturn":  # noqa: F821
    """Print one clear line on stderr and exit with ``code`` (2 for bad input)."""
    import sys

    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


Factory = Callable[..., Any]
