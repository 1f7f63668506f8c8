"""Import of a real robosuite demo.hdf5 written in the test by running robosuite's Lift."""

from __future__ import annotations

import contextlib
import io
import json

import h5py
import numpy as np
import pytest

from fgo_studio.data.import_robosuite import import_robosuite
from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import DatasetError


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    """demo.hdf5 in collect_human_demonstrations' layout: 2 demos of 12 and 9 delta-OSC steps."""
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config

    with contextlib.redirect_stdout(io.StringIO()):
        ctrl = load_composite_controller_config(controller="BASIC", robot="Panda")
    env = suite.make("Lift", robots="Panda", controller_configs=ctrl, has_renderer=False,
                     has_offscreen_renderer=False, use_camera_obs=False, control_freq=20, hard_reset=False)
    path = tmp_path_factory.mktemp("demo") / "demo.hdf5"
    rng = np.random.default_rng(0)
    eef = {}
    with h5py.File(path, "w") as f:
        grp = f.create_group("data")
        grp.attrs["env"] = "Lift"
        grp.attrs["env_info"] = json.dumps({"env_name": "Lift", "robots": ["Panda"], "controller_configs": ctrl})
        for n, T in ((1, 12), (2, 9)):
            env.reset()
            states, actions, pos = [], [], []
            for _ in range(T):
                states.append(env.sim.get_state().flatten())
                env.sim.forward()  # after mj_step site_xpos is one substep stale; observe the state itself
                pos.append(env._get_observations(force_update=True)["robot0_eef_pos"])
                a = np.concatenate([rng.uniform(-0.5, 0.5, 6), [1.0 if len(actions) > 5 else -1.0]])
                actions.append(a)
                env.step(a)
            ep = grp.create_group(f"demo_{n}")
            ep.attrs["model_file"] = env.sim.model.get_xml()
            ep.create_dataset("states", data=np.array(states))
            ep.create_dataset("actions", data=np.array(actions))
            eef[n] = np.array(pos)
    env.close()
    return path, eef


def test_import_robosuite_demo(demo_file, tmp_path):
    path, eef = demo_file
    out = tmp_path / "imported.zarr"
    r = import_robosuite(path, out, obs_mode="lowdim", progress=False)
    assert {k: r[k] for k in ("path", "n_episodes", "new_episodes", "task")} == {"path": str(out), "n_episodes": 2, "new_episodes": 2, "task": "lift"}
    assert set(r["action_source"].values()) == {"actions (delta, converted to absolute)"}
    s = ReplayStore.open(out)
    assert s.episode_ends.tolist() == [12, 21]
    assert s.attrs["source"] == "teleop" and s.attrs["import"]["input_type"] == "delta"
    with h5py.File(path, "r") as f:
        for i, n in enumerate((1, 2)):
            ep = s.get_episode(i)
            np.testing.assert_array_equal(ep["sim_state"], f[f"data/demo_{n}/states"][:])
            np.testing.assert_allclose(ep["action_delta"], f[f"data/demo_{n}/actions"][:], atol=1e-6)
            # Proprioception rebuilt from the states matches what robosuite observed live.
            np.testing.assert_allclose(ep["agent_pos"][:, :3], eef[n], atol=1e-5)
            # Absolute action = eef position + delta * 0.05 m (robosuite's OSC_POSE output scale).
            a7 = f[f"data/demo_{n}/actions"][:]
            np.testing.assert_allclose(ep["action"][:, :3], eef[n] + 0.05 * a7[:, :3], atol=1e-5)
            np.testing.assert_array_equal(ep["action"][:, 9], a7[:, 6])
    assert import_robosuite(path, out, progress=False)["new_episodes"] == 0  # resumes: nothing left


def test_import_errors(tmp_path):
    with pytest.raises(DatasetError, match="no robosuite demo file"):
        import_robosuite(tmp_path / "missing.hdf5", tmp_path / "o.zarr", progress=False)
    (tmp_path / "text.hdf5").write_text("not hdf5")
    with pytest.raises(DatasetError, match="not an HDF5 file"):
        import_robosuite(tmp_path / "text.hdf5", tmp_path / "o.zarr", progress=False)
    with h5py.File(tmp_path / "empty.hdf5", "w") as f:
        f.create_group("data").attrs["env"] = "Lift"
    with pytest.raises(DatasetError, match="no 'data/demo_N'"):
        import_robosuite(tmp_path / "empty.hdf5", tmp_path / "o.zarr", progress=False)
    with h5py.File(tmp_path / "door.hdf5", "w") as f:
        g = f.create_group("data")
        g.attrs["env"] = "Door"
        g.create_group("demo_1")
    with pytest.raises(DatasetError, match="no FGO Studio task"):
        import_robosuite(tmp_path / "door.hdf5", tmp_path / "o.zarr", progress=False)
