"""The engine's state machine: an explicit table of allowed transitions, nothing implicit."""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum


class RunState(StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"  # ending early but cleanly at the next checkpoint
    ABORTING = "aborting"  # ending at once, cleanly, as a failure
    FAULTED = "faulted"  # a monitor raised a fault; cleanup runs, then acknowledge to go idle


TRANSITIONS: dict[RunState, dict[str, RunState]] = {
    RunState.IDLE: {"start": RunState.RUNNING},
    RunState.RUNNING: {"pause": RunState.PAUSED, "stop": RunState.STOPPING, "abort": RunState.ABORTING,
                       "fault": RunState.FAULTED, "finish": RunState.IDLE},
    RunState.PAUSED: {"resume": RunState.RUNNING, "stop": RunState.STOPPING, "abort": RunState.ABORTING,
                      "fault": RunState.FAULTED},
    RunState.STOPPING: {"abort": RunState.ABORTING, "fault": RunState.FAULTED, "finish": RunState.IDLE},
    RunState.ABORTING: {"fault": RunState.FAULTED, "finish": RunState.IDLE},
    RunState.FAULTED: {"finish": RunState.IDLE},
}


class TransitionError(RuntimeError):
    pass


class StateMachine:
    def __init__(self, on_change: Callable[[RunState, RunState, str], None] | None = None) -> None:
        self.state = RunState.IDLE
        self._on_change = on_change

    def can(self, event: str) -> bool:
        return event in TRANSITIONS[self.state]

    def fire(self, event: str) -> RunState:
        try:
            new = TRANSITIONS[self.state][event]
        except KeyError:
            raise TransitionError(f"'{event}' is not allowed while {self.state.value}") from None
        old, self.state = self.state, new
        if self._on_change is not None:
            self._on_change(old, new, event)
        return new
