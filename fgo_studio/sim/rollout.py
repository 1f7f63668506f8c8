"""Record one episode of a scripted expert (optionally with human-likeness noise).

Each step ``t`` stores the observation of the state *before* the action and the action taken
(DP3 / diffusion_policy convention). With ``render=False`` nothing is rendered; point clouds can
be rebuilt later from ``sim_state`` with the same :class:`~fgo_studio.sim.observations.ObservationPipeline`.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.errors import ConfigError
from fgo_studio.sim.human_noise import HumanNoise


PAPER_SUCCESS_HOLD = 11
"""The paper's rule (robosuite's ``task_completion_hold_count``, as HenryWJL/fgo's
``fgo/env/robosuite_env.py`` uses it): an evaluation episode succeeds only once the task's
check has held for this many consecutive control steps. FGO Studio's evaluation default is 1
(the first step the check holds)."""


class SuccessHold:
    """Counts consecutive successful steps; :meth:`update` says when the episode counts as a success.

    Args:
        hold: consecutive steps [>= 1] the success check must hold (1: the first success).
    """

    def __init__(self, hold: int = 1) -> None:
        if int(hold) < 1:
            raise ConfigError(f"success_hold must be >= 1 consecutive steps, got {hold}")
        self.hold = int(hold)
        self.run = 0

    def reset(self) -> None:
        self.run = 0

    def update(self, ok: bool) -> bool:
        """Feed one step's check; True once it has held ``hold`` steps in a row."""
        self.run = self.run + 1 if ok else 0
        return self.run >= self.hold


def record_episode(
    env,
    expert,
    noise: HumanNoise | None = None,
    rng: np.random.Generator | None = None,
    render: bool = True,
    seed: int | None = None,
    max_steps: int | None = None,
    stop_on_success: bool = True,
) -> tuple[dict[str, np.ndarray], bool]:
    """Run ``expert`` in ``env`` from a fresh reset and return the episode and its success.

    Args:
        env: a :class:`~fgo_studio.sim.env.SimEnv`.
        expert: a :class:`~fgo_studio.sim.experts.ScriptedExpert`.
        noise: a :class:`HumanNoise` (reset with ``rng`` here) or None for the clean expert.
        rng: generator for the expert and the noise (default ``default_rng(seed)``).
        render: also store ``point_cloud_<camera>`` for every task camera.
        seed: seed of ``env.reset`` (object placement); None keeps robosuite's own draw.
        max_steps: step limit (default ``env.spec.episode_length``).
        stop_on_success: end once success has held ``env.spec.success_hold`` steps.
    Returns:
        ``(episode, success)``. ``episode`` maps the keys of docs/interfaces.md to arrays of
        length ``T``: ``action (T, 10) f32``, ``action_delta (T, 7) f32``, ``agent_pos (T, 16) f32``,
        ``object_state (T, D) f32``, ``sim_state (T, S) f64``, ``joint_pos (T, 7) f64``,
        ``timestamp (T,) f64`` and, when rendering, ``point_cloud_<camera> (T, P, 3) f32``.
    Raises:
        ObservationError: a frame had NaN or impossible depth (the episode is not returned).
    """
    rng = rng if rng is not None else np.random.default_rng(seed)
    env.reset(seed=seed)
    expert.reset(env, rng)
    if noise is not None:
        noise.reset(rng)
    pipe = env.pipeline
    if render:
        pipe.ensure_renderer()
    limit = env.spec.episode_length if max_steps is None else int(max_steps)
    keys = ["action", "action_delta", "agent_pos", "object_state", SIM_STATE_KEY, "joint_pos", "timestamp"]
    if render:
        keys += list(env.spec.point_cloud_keys())
    ep: dict[str, list] = {k: [] for k in keys}
    success, held = False, 0
    for t in range(limit):
        env.raw.sim.forward()
        ep["agent_pos"].append(pipe.agent_pos())
        ep["object_state"].append(pipe.object_state())
        ep[SIM_STATE_KEY].append(env.get_state())
        ep["joint_pos"].append(pipe.joint_positions())
        ep["timestamp"].append(t * env.spec.dt)
        if render:
            for k, v in pipe.point_clouds().items():
                ep[k].append(v)
        action = noise.command(expert, env) if noise is not None else expert.act(env)
        _, info = env.step(action, observe=False)
        ep["action"].append(action)
        if "action_delta" in info:  # robosuite tasks; the Adroit tasks' actions have no delta form
            ep["action_delta"].append(info["action_delta"])
        held = held + 1 if info["success"] else 0
        success = success or info["success"]
        if stop_on_success and held >= env.spec.success_hold:
            break
    dtypes = {SIM_STATE_KEY: np.float64, "joint_pos": np.float64, "timestamp": np.float64}
    out = {k: np.asarray(v, dtype=dtypes.get(k, np.float32)) for k, v in ep.items() if len(v) or k != "action_delta"}
    return out, bool(success)
