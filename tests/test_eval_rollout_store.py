"""An evaluation run in a job folder stores each episode (states, actions, planned chunks) for playback."""

import numpy as np
import pytest

from fgo_studio.errors import ConfigError
from tests.test_eval_rollouts import make_ckpt, strip_latency
from trainers.evaluate.runner import ROLLOUT_KEYS, EvalConfig, load_rollout, run_eval


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    return make_ckpt(d / "fgo.pt", "fgo", 0)


def test_rollouts_are_stored_and_replay_the_episode(ckpt, tmp_path):
    from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env

    run = tmp_path / "job"
    base = dict(checkpoints=(ckpt,), episodes=2, seed=3, max_steps=12, threads=1)
    res = run_eval(EvalConfig(**base, out=str(run / "results.json")), run_dir=run, progress=False)
    plain = run_eval(EvalConfig(**base, out=str(tmp_path / "plain.json")), progress=False)
    eps = res["checkpoints"][0]["episodes"]
    # recording does not change the rollout; only the "rollout" file name is added
    assert [{k: v for k, v in e.items() if k != "rollout"} for e in strip_latency(res)[0]] == strip_latency(plain)[0]
    assert "rollout" not in plain["checkpoints"][0]["episodes"][0]
    assert [e["rollout"] for e in eps] == ["rollouts/00/seed_00003.npz", "rollouts/00/seed_00004.npz"]

    r = load_rollout(run / eps[0]["rollout"])
    assert set(r) == set(ROLLOUT_KEYS)
    T = eps[0]["length"]
    assert T == 12 and r["actions"].shape == (T, 10) and r["states"].shape[0] == T + 1
    assert r["eef_pos"].shape == (T + 1, 3) and r["joint_pos"].shape == (T + 1, 7)
    assert r["chunks"].shape == (eps[0]["n_plans"], 16, 10) and list(r["chunk_steps"]) == [0, 8]
    off = int(r["chunk_offset"])
    assert off == 1
    # the executed actions are the planned chunk's slice from the offset
    np.testing.assert_allclose(r["actions"][:8], r["chunks"][0, off : off + 8], rtol=0, atol=1e-6)
    np.testing.assert_allclose(r["actions"][8:12], r["chunks"][1, off : off + 4], rtol=0, atol=1e-6)
    # the stored states rebuild the stored end-effector path in a fresh env
    env = make_dataset_env("lift", obs_mode="lowdim", model_seed=MODEL_SEED)
    try:
        for k in (0, 5, T):
            env.set_state(r["states"][k])
            np.testing.assert_allclose(env.eef_pose()[0], r["eef_pos"][k], atol=1e-5)
    finally:
        env.close()
    assert np.linalg.norm(r["eef_pos"][-1] - r["eef_pos"][0]) > 1e-3  # the arm moved
    # the two seeds are different episodes
    r2 = load_rollout(run / eps[1]["rollout"])
    assert not np.allclose(r2["states"][0], r["states"][0])


def test_load_rollout_names_a_bad_file(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(ConfigError, match="cannot read rollout file"):
        load_rollout(bad)
    np.savez(tmp_path / "y.npz", actions=np.zeros((2, 10)))
    with pytest.raises(ConfigError, match="lacks keys"):
        load_rollout(tmp_path / "y.npz")
