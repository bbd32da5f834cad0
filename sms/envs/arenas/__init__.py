"""Arenas: the worlds a walker is put into (see :class:`FloorArena`)."""
from sms.envs.arenas.floor import FloorArena

__all__ = ["FloorArena"]
