"""The recording session in process: the state machine, discard leaving no trace, re-record,
continuing a dataset, the step limit, and the keyboard and gizmo sources moving the target."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import DatasetError
from recorders.session import RecordingSession, SessionConfig
from recorders.sources.gizmo import GizmoSource, wxyz_from_matrix
from recorders.sources.keyboard import KeyboardConfig, KeyboardSource
from recorders.sources.scripted import ScriptedSource
from tests._record_helpers import lift_env


@pytest.fixture(scope="module")
def env():
    e = lift_env()
    yield e
    e.close()


def _tree_digest(path: str) -> dict[str, str]:
    out = {}
    for root, _, files in os.walk(path):
        for f in files:
            if f == ".lock":
                continue
            p = os.path.join(root, f)
            out[os.path.relpath(p, path)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


def test_scripted_episodes_are_saved_states_first_and_discard_leaves_no_trace(env, tmp_path):
    out = str(tmp_path / "s.zarr")
    s = RecordingSession(env, ScriptedSource("lift"), SessionConfig(out=out, realtime=False, episodes=1))
    s.run()
    assert len(s.saved) == 1 and s.saved[0].success and s.saved[0].task_success
    n = s.saved[0].steps
    s.close()
    # a second episode, discarded half-way: the files on disk do not change at all
    digest = _tree_digest(out)
    s = RecordingSession(env, ScriptedSource("lift"), SessionConfig(out=out, realtime=False))
    for _ in range(10):
        s.step()
    assert s.recording and s.episode_steps == 10
    s.command("discard")
    s.step()
    assert s.discarded == 1 and s.episode_steps == 0
    s.close()
    assert _tree_digest(out) == digest
    store = ReplayStore.open(out)
    ep = store.get_episode(0)
    assert store.n_episodes == 1 and len(ep["action"]) == n
    assert ep[SIM_STATE_KEY].dtype == np.float64 and ep["action"].shape == (n, 10)
    assert np.all(np.diff(ep["timestamp"]) > 0)
    # step 0 holds the state before the first action: the reset placement of the stored seed
    seed = store.attrs["teleop"]["episodes"][0]["seed"]
    env.reset(seed=seed)
    np.testing.assert_allclose(env.get_state()[1:], ep[SIM_STATE_KEY][0][1:], atol=1e-9)
    assert np.abs(ep[SIM_STATE_KEY][-1][1:] - ep[SIM_STATE_KEY][0][1:]).max() > 0.01  # and the arm moved


def test_rerecord_restarts_from_the_same_placement_and_discard_draws_a_new_one(env, tmp_path):
    s = RecordingSession(env, KeyboardSource(), SessionConfig(out=str(tmp_path / "r.zarr"), realtime=False))
    try:
        first = s._seed
        state0 = env.get_state()
        for _ in range(3):
            s.step()
        s.command("rerecord")
        s.step()
        assert s._seed == first and s.recording and s.episode_steps == 0
        np.testing.assert_allclose(env.get_state()[1:], state0[1:])
        s.command("discard")
        s.step()
        assert s._seed != first
    finally:
        s.close()


def test_rerecord_after_a_save_removes_that_episode_and_records_it_again(env, tmp_path):
    from fgo_studio.data.generate import generate_dataset

    out = str(tmp_path / "rr.zarr")
    generate_dataset("lift", 1, out=out, obs_mode="lowdim", progress=False)  # an older episode
    before = ReplayStore.open(out).get_episode(0)["action"]
    s = RecordingSession(env, KeyboardSource(), SessionConfig(out=out, realtime=False, auto_start=False))
    try:
        s.command("start")
        for _ in range(6):
            s.step()
        s.command("save")
        s.step()
        saved = s.saved[-1]
        assert saved.index == 1 and ReplayStore.open(out).n_episodes == 2
        s.command("rerecord")  # nothing recorded since the save: the saved episode goes
        s.step()
        assert s.saved == [] and s._seed == saved.seed and s.state == "idle"
        with ReplayStore.open(out) as r:
            assert r.n_episodes == 1 and r.attrs["teleop"]["episodes"] == []
            np.testing.assert_array_equal(r.get_episode(0)["action"], before)
        env_state = env.get_state()
        env.reset(seed=saved.seed)
        np.testing.assert_allclose(env_state[1:], env.get_state()[1:], atol=1e-9)  # the same placement
        s.command("rerecord")  # nothing of this session left to remove: the older episode stays
        s.step()
        assert ReplayStore.open(out).n_episodes == 1
        s.command("start")
        for _ in range(4):
            s.step()
        s.command("save")
        s.step()
    finally:
        s.close()
    with ReplayStore.open(out) as r:
        assert r.episode_lengths.tolist()[1] == 4 and r.attrs["teleop"]["episodes"][0]["index"] == 1
        assert r.attrs["teleop"]["episodes"][0]["seed"] == saved.seed


def test_recording_continues_an_existing_dataset_and_refuses_another_task(env, tmp_path):
    from fgo_studio.data.generate import generate_dataset

    out = str(tmp_path / "gen.zarr")
    generate_dataset("lift", 1, out=out, obs_mode="lowdim", progress=False)
    s = RecordingSession(env, ScriptedSource("lift"), SessionConfig(out=out, realtime=False, episodes=1))
    s.run()
    s.close()
    with ReplayStore.open(out) as store:
        assert store.n_episodes == 2 and store.attrs["source"] == "scripted"
        assert store.attrs["teleop"]["episodes"][0]["index"] == 1
    from fgo_studio.data.store import ReplayStore as RS

    other = str(tmp_path / "other.zarr")
    RS.create(other, {"task": "stack", "control_rate": 20.0, "action_space": "abs_pos3_rot6d_gripper1", "source": "teleop"}).close()
    with pytest.raises(DatasetError, match="task 'stack'"):
        RecordingSession(env, KeyboardSource(), SessionConfig(out=other, realtime=False))


def test_keyboard_presses_nudge_the_target_and_the_step_limit_saves(env, tmp_path):
    kb = KeyboardSource(KeyboardConfig(pos_step=0.01, rot_step_deg=5.0))
    s = RecordingSession(env, kb, SessionConfig(out=str(tmp_path / "k.zarr"), realtime=False, max_steps=6))
    try:
        p0, R0, _ = s.target
        assert kb.press("i") and kb.press("U") and not kb.press("w")  # W belongs to viser's camera
        s.step()
        np.testing.assert_allclose(s.target[0], p0 + [0.01, 0.0, 0.01], atol=1e-12)
        kb.press("B")  # yaw +5°
        kb.press("G")  # close the gripper
        s.step()
        from scipy.spatial.transform import Rotation

        ang = Rotation.from_matrix(s.target[1] @ R0.T).as_rotvec()
        np.testing.assert_allclose(ang, [0.0, 0.0, np.radians(5.0)], atol=1e-9)
        assert s.target[2] == 1.0
        for _ in range(10):
            kb.press("I")  # 10 cm in one step: the safety filter allows 3 cm
        s.step()
        np.testing.assert_allclose(s.target[0][0] - p0[0], 0.01 + 0.03, atol=1e-9)
        assert s.limited_steps == 1
        kb.press("Y")  # the user's success mark
        for _ in range(3):
            s.step()
        assert len(s.saved) == 1 and s.saved[0].steps == 6 and s.saved[0].user_mark and not s.saved[0].task_success
    finally:
        s.close()


def test_gizmo_target_is_followed_within_the_step_limit(env, tmp_path):
    gz = GizmoSource()
    s = RecordingSession(env, gz, SessionConfig(out=str(tmp_path / "g.zarr"), realtime=False))
    try:
        p0, R0, _ = s.target
        s.step()
        np.testing.assert_allclose(s.target[0], p0, atol=1e-12)  # no gizmo update yet: hold
        gz.set_target(p0 + [0.0, 0.05, 0.0], wxyz_from_matrix(R0))
        s.step()
        np.testing.assert_allclose(s.target[0], p0 + [0.0, 0.03, 0.0], atol=1e-9)
        s.step()
        np.testing.assert_allclose(s.target[0], p0 + [0.0, 0.05, 0.0], atol=1e-9)
        gz.set_target([np.nan, 0.0, 0.0], [1, 0, 0, 0])  # a broken update is ignored
        gz.set_target(p0 + [0.0, 0.0, 5.0], wxyz_from_matrix(R0))  # far above the box: clamped
        for _ in range(40):
            s.step()
        assert s.target[0][2] == pytest.approx(s.spec.crop_max[2])
    finally:
        s.close()
