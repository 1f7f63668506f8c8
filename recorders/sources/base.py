"""The one interface every input source implements.

A source is polled by the recording session once per control step (20 Hz). It returns a
:class:`SourceCommand`: the target end-effector pose in the WORLD frame (the frame of the 10-D
absolute action, docs/interfaces.md), a gripper command in [−1, 1], whether the operator is
engaged (clutch held) and the events raised since the last poll. A source never steps the env
and never writes data; the session does both, after its safety filter
(:mod:`recorders.safety`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

EVENTS = ("save", "discard", "reset", "success", "stop")
"""Events a source may raise: save the episode, discard it, reset the scene, mark the episode a
success (the user's mark), stop the session."""


@dataclass
class SourceCommand:
    """What a source asks for at one control step.

    Attributes:
        pos: target eef (``grip_site``) position ``(3,)`` [m], world frame; None holds the pose.
        R: target world-from-eef rotation ``(3, 3)``; None holds the orientation.
        gripper: −1 open … +1 closed.
        engaged: the operator is driving the robot (clutch held). When False the session holds
            the last target whatever ``pos``/``R`` say.
        events: names from :data:`EVENTS`, oldest first.
        t_input: ``time.monotonic()`` at which the input behind this command arrived (for the
            pose-to-action latency); None when the source has no such time.
        t_sent: the sender's own timestamp of that input (the pose message's ``t``), if any.
    """

    pos: np.ndarray | None = None
    R: np.ndarray | None = None
    gripper: float = -1.0
    engaged: bool = False
    events: list[str] = field(default_factory=list)
    t_input: float | None = None
    t_sent: float | None = None


class Source:
    """Base class of the input sources (one per file in :mod:`recorders.sources`).

    Subclasses implement :meth:`poll`; :meth:`start`, :meth:`reset`, :meth:`close` and
    :meth:`status` are optional. Events may be pushed from any thread with :meth:`emit`.
    """

    name = "source"
    """Short name stored with each recorded episode (``vr``, ``keyboard``, ``gizmo``, ``scripted``)."""

    def __init__(self) -> None:
        self._events: list[str] = []
        self._ev_lock = threading.Lock()

    def start(self) -> None:
        """Open whatever the source needs (a server, a terminal); called once."""

    def reset(self, env, target_pos: np.ndarray, target_R: np.ndarray) -> None:
        """Called after every env reset with the eef pose the session now holds."""

    def poll(self, env, now: float, target_pos: np.ndarray, target_R: np.ndarray) -> SourceCommand:
        """The command for this control step.

        Args:
            env: the :class:`~fgo_studio.sim.env.SimEnv` (read only).
            now: ``time.monotonic()`` of this step.
            target_pos: ``(3,)`` target the session commanded last (after its safety filter).
            target_R: ``(3, 3)`` rotation the session commanded last.
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release what :meth:`start` opened."""

    def status(self) -> dict:
        """A small JSON-ready dict for the user (connection, counts, key map)."""
        return {"source": self.name}

    # --- events ---------------------------------------------------------------------------------
    def emit(self, name: str) -> None:
        """Queue an event (thread-safe); unknown names raise ``ValueError``."""
        if name not in EVENTS:
            raise ValueError(f"unknown event {name!r}; expected one of {EVENTS}")
        with self._ev_lock:
            self._events.append(name)

    def take_events(self) -> list[str]:
        """Events queued since the last call, oldest first."""
        with self._ev_lock:
            ev, self._events = self._events, []
        return ev

    def __enter__(self) -> "Source":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
