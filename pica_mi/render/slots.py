"""One Mitsuba scene per batch element: the slot pool every differentiable renderer uses.

Mitsuba's differentiable ``mi.render`` replays the scene in the backward pass, so the scene
must still hold a batch element's inputs (mesh, camera, maps, field) when ``backward`` runs.
Renders whose gradients are pending together therefore need scenes of their own: slot ``k``
is the scene of batch element ``k``, built on first use and kept.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

SlotT = TypeVar("SlotT")


class SlotPool(Generic[SlotT]):
    """Slots built by ``make_slot()`` on first use of their index and kept afterwards."""

    def __init__(self, make_slot: Callable[[], SlotT]):
        self._make_slot = make_slot
        self._slots: list[SlotT] = []

    def __getitem__(self, index: int) -> SlotT:
        if index < 0:
            raise IndexError(f"slot index must be >= 0, got {index}")
        while len(self._slots) <= index:
            self._slots.append(self._make_slot())
        return self._slots[index]

    def __len__(self) -> int:
        return len(self._slots)
