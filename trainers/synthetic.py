"""Tiny synthetic low-dimensional datasets and batches, for tests and the training benchmark.

Episodes follow smooth random trajectories so a policy has something learnable: the action is a
sum of a few low-frequency sinusoids, and the observations are noisy linear functions of it.
"""

from __future__ import annotations

import os

import numpy as np

from fgo_studio.data.schema import SIM_STATE_KEY

AGENT_POS_DIM, OBJECT_STATE_DIM, ACTION_DIM = 16, 10, 10


def synthetic_episode(T: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One episode of length ``T``: ``action (T, 10)``, ``agent_pos (T, 16)``, ``object_state (T, 10)``,
    ``sim_state (T, 32)``, ``joint_pos (T, 7)`` and ``timestamp (T,)`` at 20 Hz."""
    t = np.arange(T) / 20.0
    freqs = rng.uniform(0.1, 1.0, size=(3, ACTION_DIM))
    phases = rng.uniform(0, 2 * np.pi, size=(3, ACTION_DIM))
    amps = rng.uniform(0.05, 0.3, size=(3, ACTION_DIM))
    # around a Panda-like home pose: eef at (-0.1, 0, 1.0) m pointing down, gripper open
    home = np.array([-0.1, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, -0.5])
    action = home + (amps[None] * np.sin(2 * np.pi * freqs[None] * t[:, None, None] + phases[None])).sum(1)
    W = rng.standard_normal((ACTION_DIM, AGENT_POS_DIM)) * 0.5
    agent_pos = action @ W + 0.01 * rng.standard_normal((T, AGENT_POS_DIM))
    object_state = np.tile(rng.uniform(-0.2, 0.2, OBJECT_STATE_DIM), (T, 1)) + 0.01 * rng.standard_normal((T, OBJECT_STATE_DIM))
    return {
        "action": action.astype(np.float32),
        "agent_pos": agent_pos.astype(np.float32),
        "object_state": object_state.astype(np.float32),
        SIM_STATE_KEY: rng.standard_normal((T, 32)),
        "joint_pos": np.cumsum(0.01 * rng.standard_normal((T, 7)), axis=0),
        "timestamp": t,
    }


def make_synthetic_store(path: str | os.PathLike, n_episodes: int = 4, T: int = 40, seed: int = 0) -> str:
    """Create a :class:`fgo_studio.data.store.ReplayStore` at ``path`` with random episodes; returns the path."""
    from fgo_studio.data.store import ReplayStore

    rng = np.random.default_rng(seed)
    store = ReplayStore.create(path, {"task": "synthetic", "control_rate": 20, "action_space": "abs_pose_6d", "source": "synthetic"})
    try:
        for _ in range(n_episodes):
            store.append_episode(synthetic_episode(T, rng))
    finally:
        store.close()
    return os.fspath(path)
