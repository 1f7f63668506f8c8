"""The "Simulation" panel: reset with a seed, play/pause/step the task's scripted expert.

Play steps the env at the task's control rate (20 Hz) on the studio worker. A rollout stops on
its own once success has held ``spec.success_hold`` steps or the episode length is reached.
Tasks without a scripted expert fall back to holding the current end-effector pose.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.errors import ConfigError
from viewers.panels.base import PlayingPanel, md_escape

TICKER = "simulation"


class SimulationPanel(PlayingPanel):
    """Reset (seed), Play/Pause and Step of a scripted-expert rollout, with step count and success.

    Attributes (written on the worker thread, read anywhere):
        t: control steps since the last reset.
        success: the task's success check after the last step.
        success_steps: consecutive steps with success.
        seed: seed of the last reset.
    """

    ticker = TICKER

    title = "Simulation"

    def build(self) -> None:
        gui = self.server.gui
        self.t = 0
        self.success = False
        self.success_steps = 0
        self.seed = 0
        self.expert = None
        self.expert_error: str | None = None
        self.seed_input = gui.add_number("Seed", initial_value=0, min=0, step=1, hint="Seed of the object placement.")
        self.reset_button = gui.add_button("Reset", hint="New episode with this seed.")
        self.play_button = gui.add_button("Play", hint="Run the scripted expert at the control rate.")
        self.step_button = gui.add_button("Step", hint="One control step of the scripted expert.")
        self.add_status()

        @self.reset_button.on_click
        def _(_) -> None:
            self.stop()
            self.submit(self.reset, int(self.seed_input.value))

        self.play_button.on_click(lambda _: self.toggle_play())

        @self.step_button.on_click
        def _(_) -> None:
            self.stop()
            self.ctx.activate(self)
            self.submit(self.step)

    def start(self) -> None:
        """The first episode (seed 0), before any other panel uses the env."""
        self.submit(self.reset, 0).result(timeout=60)

    # --- worker-thread work ----------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """Reset the env with ``seed`` and restart the expert (worker thread)."""
        env = self.ctx.env
        env.reset(seed=seed)
        self.seed, self.t, self.success, self.success_steps = seed, 0, env.is_success(), 0
        try:
            from fgo_studio.sim import make_expert

            self.expert = make_expert(env.spec.name)
            self.expert.reset(env, np.random.default_rng(seed))
            self.expert_error = None
        except ConfigError as e:  # the task has no scripted expert: hold the pose instead
            self.expert, self.expert_error = None, str(e)
        self.ctx.push_scene()
        self.refresh()

    def step(self) -> dict:
        """One control step of the expert, or of a hold action without one (worker thread)."""
        env = self.ctx.env
        if self.expert is None and self.expert_error is None:
            self.reset(self.seed)
        action = self.expert.act(env) if self.expert is not None else env.current_action()
        _, info = env.step(action, observe=False)
        self.t += 1
        self.success = bool(info["success"])
        self.success_steps = self.success_steps + 1 if self.success else 0
        self.ctx.push_scene()
        self.refresh()
        return info

    def _tick(self) -> bool:
        spec = self.ctx.env.spec
        if self.t >= spec.episode_length or self.success_steps >= spec.success_hold:
            self._set_play_label("Play")
            self.refresh()
            return False
        self.step()
        return True

    # --- control (any thread) --------------------------------------------------------------------
    def play(self) -> None:
        """Start (or continue) the rollout; a finished episode is reset first."""
        self.ctx.activate(self)
        spec = self.ctx.env.spec
        if self.t >= spec.episode_length or self.success_steps >= spec.success_hold:
            self.submit(self.reset, int(self.seed_input.value))
        self._start_playing()

    def refresh(self) -> None:
        """Redraw the status line from the current counters."""
        spec = self.ctx.env.spec
        ok = "**yes**" if self.success else "no"
        if self.expert is not None:
            driver = f"scripted expert, phase `{self.expert.phase_name}`"
        elif self.expert_error is not None:
            driver = f"hold pose ({md_escape(self.expert_error)})"
        else:
            driver = "scripted expert"
        self.set_status(
            f"Task `{spec.name}` · seed {self.seed}  \nStep **{self.t}** / {spec.episode_length}  \n"
            f"Success: {ok}  \nDriver: {driver}"
        )
