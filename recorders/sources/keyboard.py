"""Keyboard teleoperation: each key press nudges the end-effector target by a fixed step.

One key map serves the browser (viser ``gui.add_command(hotkey=...)``, see the Record tab) and
the terminal (:mod:`recorders.sources.terminal_keyboard`). Viser's camera owns W/A/S/D, Q/E and
the arrow keys, so the map uses other letters; LeRobot moved from arrows to letters for SSH too.
Each nudge is applied to the target the session commanded last, so the target never drifts away
from the robot when the session's safety filter clamps it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError
from recorders.sources.base import EVENTS, Source, SourceCommand

MOTIONS: dict[str, tuple[str, int, float]] = {
    # action: (kind, world axis, sign)
    "x+": ("pos", 0, +1.0), "x-": ("pos", 0, -1.0),
    "y+": ("pos", 1, +1.0), "y-": ("pos", 1, -1.0),
    "z+": ("pos", 2, +1.0), "z-": ("pos", 2, -1.0),
    "roll+": ("rot", 0, +1.0), "roll-": ("rot", 0, -1.0),
    "pitch+": ("rot", 1, +1.0), "pitch-": ("rot", 1, -1.0),
    "yaw+": ("rot", 2, +1.0), "yaw-": ("rot", 2, -1.0),
}
ACTIONS = (*MOTIONS, "gripper", *EVENTS)

DEFAULT_KEYMAP: dict[str, str] = {
    "I": "x+", "K": "x-", "J": "y+", "L": "y-", "U": "z+", "O": "z-",
    "Z": "roll+", "X": "roll-", "C": "pitch+", "V": "pitch-", "B": "yaw+", "N": "yaw-",
    "G": "gripper", "P": "save", "Y": "success", "F": "discard", "R": "reset",
}
"""Key (upper-case letter) -> action. None of viser's camera keys (W A S D Q E, arrows)."""

ACTION_HELP = {
    "x+": "forward (+x)", "x-": "back (−x)", "y+": "left (+y)", "y-": "right (−y)", "z+": "up (+z)", "z-": "down (−z)",
    "roll+": "roll +", "roll-": "roll −", "pitch+": "pitch +", "pitch-": "pitch −", "yaw+": "yaw +", "yaw-": "yaw −",
    "gripper": "open / close the gripper", "save": "save the episode", "success": "mark the episode a success",
    "discard": "discard the episode", "reset": "reset the scene", "stop": "stop recording",
}


@dataclass(frozen=True)
class KeyboardConfig:
    """Key map and step sizes of the keyboard sources."""

    pos_step: float = 0.01
    """Target motion per key press [m]."""
    rot_step_deg: float = 5.0
    """Target rotation per key press [deg], about the world axis."""
    keymap: tuple[tuple[str, str], ...] = tuple(DEFAULT_KEYMAP.items())
    """(key, action) pairs; actions from :data:`ACTIONS`."""

    def __post_init__(self) -> None:
        if not (self.pos_step > 0 and self.rot_step_deg > 0):
            raise ConfigError(f"key steps must be > 0, got {self.pos_step=} {self.rot_step_deg=}")
        bad = [a for _, a in self.keymap if a not in ACTIONS]
        if bad:
            raise ConfigError(f"keymap actions must be in {ACTIONS}, got {bad}")
        keys = [k.upper() for k, _ in self.keymap]
        if len(set(keys)) != len(keys):
            raise ConfigError(f"keymap binds a key twice: {keys}")

    def keys(self) -> dict[str, str]:
        return {k.upper(): a for k, a in self.keymap}

    def help_lines(self) -> list[str]:
        """``"I  forward (+x)"`` lines, in key-map order."""
        return [f"{k:<6} {ACTION_HELP.get(a, a)}" for k, a in self.keymap]


class KeyboardSource(Source):
    """Key presses (from any thread: :meth:`press` / :meth:`act`) nudge the target each step."""

    name = "keyboard"

    def __init__(self, config: KeyboardConfig = KeyboardConfig()) -> None:
        super().__init__()
        self.config = config
        self._map = config.keys()
        self._lock = threading.Lock()
        self._pending: list[str] = []
        self._gripper = -1.0
        self.presses = 0

    def press(self, key: str) -> bool:
        """A key went down; returns whether it is bound."""
        action = self._map.get(key.upper())
        if action is None:
            return False
        self.act(action)
        return True

    def act(self, action: str) -> None:
        """Queue one action of :data:`ACTIONS` (events are raised at once)."""
        if action not in ACTIONS:
            raise ValueError(f"unknown keyboard action {action!r}; expected one of {ACTIONS}")
        self.presses += 1
        if action in EVENTS:
            self.emit(action)
            return
        with self._lock:
            self._pending.append(action)

    def reset(self, env, target_pos, target_R) -> None:
        with self._lock:
            self._pending.clear()
            self._gripper = -1.0

    def poll(self, env, now, target_pos, target_R) -> SourceCommand:
        with self._lock:
            pending, self._pending = self._pending, []
            pos = np.array(target_pos, np.float64)
            R = np.array(target_R, np.float64)
            for a in pending:
                if a == "gripper":
                    self._gripper = -self._gripper
                    continue
                kind, axis, sign = MOTIONS[a]
                if kind == "pos":
                    pos[axis] += sign * self.config.pos_step
                else:
                    v = np.zeros(3)
                    v[axis] = sign * np.radians(self.config.rot_step_deg)
                    R = Rotation.from_rotvec(v).as_matrix() @ R
            gripper = self._gripper
        return SourceCommand(pos, R, gripper, True, self.take_events(), now if pending else None)

    def status(self) -> dict:
        return {"source": self.name, "keys": self.config.help_lines(), "presses": self.presses}
