"""A ``generate`` job: scripted Lift demonstrations in a real worker process, with progress events."""

import sys

from fgo_studio.data.store import ReplayStore
from trainers.jobs.manager import JobManager
from trainers.run_folder import read_events


def test_generate_job_writes_the_dataset_and_reports_progress(tmp_path):
    jm = JobManager(tmp_path / "runs", python=sys.executable)
    out = tmp_path / "data" / "lift.zarr"
    cfg = {"task": "lift", "episodes": 2, "noise": "human", "seed": 0, "out": str(out), "obs_mode": "lowdim"}
    jm.submit("generate", {"config": cfg}, name="gen")
    rec = jm.wait("gen", timeout=240)
    assert rec.state == "finished", (rec.error, (tmp_path / "runs" / "gen" / "worker.log").read_text()[-2000:])
    evs = read_events(tmp_path / "runs" / "gen" / "events.jsonl", "progress")
    assert evs and evs[-1]["step"] == 2 and evs[-1]["progress"] == 1.0 and evs[-1]["total"] == 2
    assert evs[-1]["result"]["n_episodes"] == 2
    assert [e["step"] for e in evs] == sorted(e["step"] for e in evs)  # counts only grow
    with ReplayStore.open(out, mode="r") as store:
        assert store.n_episodes == 2 and "agent_pos" in store.keys() and store.attrs["noise"]["kind"] == "human"


def test_generate_job_with_a_bad_config_fails_with_its_reason(tmp_path):
    jm = JobManager(tmp_path / "runs", python=sys.executable)
    jm.submit("generate", {"config": {"task": "lift", "episodes": 0, "out": str(tmp_path / "x.zarr")}}, name="bad")
    rec = jm.wait("bad", timeout=60)
    assert rec.state == "failed" and "episodes' >= 1" in rec.error
