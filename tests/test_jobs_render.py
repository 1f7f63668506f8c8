"""A dataset-render job runs 'fgo-studio dataset render' in its own worker process."""

from fgo_studio.data.generate import generate_dataset
from fgo_studio.data.store import ReplayStore
from trainers.jobs.manager import JobManager


def test_render_job_fills_observation_keys(tmp_path):
    path = tmp_path / "lift.zarr"
    generate_dataset("lift", 1, noise="none", seed=0, out=path, obs_mode="none", progress=False)
    with ReplayStore.open(path) as s:
        assert "object_state" not in s.keys()
    jm = JobManager(tmp_path / "runs")
    jm.submit("render", {"argv": [str(path), "--obs", "lowdim"]}, name="render")
    rec = jm.wait("render", timeout=180)
    assert rec.state == "finished", (tmp_path / "runs" / "render" / "worker.log").read_text()[-2000:]
    with ReplayStore.open(path) as s:
        assert {"agent_pos", "object_state"} <= set(s.keys())
        ep = s.get_episode(0)
        assert ep["object_state"].shape[0] == ep["action"].shape[0]
