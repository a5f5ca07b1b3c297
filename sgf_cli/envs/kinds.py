"""Kinds of task by the constants they share, for code that reads more than the Task interface.

    if isinstance(task, PointMass):   # narrows a Task to one whose dt, damping, a_max, v_max it may read
        ...

The protocols are runtime-checkable: a task is of a kind when it has the members, whichever class it is.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable


@runtime_checkable
class SquareArena(Protocol):
    """A task in a square arena of side `arena` centred at the origin, `half` its half side (every task so far)."""

    @property
    def arena(self) -> float: ...

    @property
    def half(self) -> float: ...


@runtime_checkable
class PointMass(SquareArena, Protocol):
    """A task whose agents are damped point masses stepped every `dt` (rendezvous, pursuit): the dynamics
    that sgf export writes down and sgf record inverts."""

    @property
    def dt(self) -> float: ...

    @property
    def damping(self) -> float: ...

    @property
    def a_max(self) -> float: ...

    @property
    def v_max(self) -> float: ...


__all__ = ["PointMass", "SquareArena"]
