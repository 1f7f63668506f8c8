"""A real training job: progress from its event log, cancel (SIGTERM → checkpoint → exit 0), resume."""

import time

from fgo_studio.checkpoint import load_checkpoint
from trainers.jobs.manager import JobManager
from trainers.run_folder import read_events
from trainers.synthetic import make_synthetic_store


def test_train_job_cancel_then_resume_to_the_end(tmp_path):
    ds = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=3, T=24, seed=2)
    jm = JobManager(tmp_path / "runs")
    config = dict(dataset=ds, policy="dp3", steps=100000, batch_size=2, down_dims=[8, 16], val_every=0,
                  ckpt_every=0, log_every=1, threads=1, device="cpu", num_inference_steps=2)
    rec = jm.submit("train", {"config": config}, name="t")
    assert rec.state == "running"
    events = tmp_path / "runs" / "t" / "events.jsonl"
    deadline = time.monotonic() + 120
    while len(read_events(events, "train")) < 3:
        assert time.monotonic() < deadline and jm.get("t").state == "running", (tmp_path / "runs" / "t" / "worker.log").read_text()[-3000:]
        jm.tick()
        time.sleep(0.1)
    assert jm.progress("t")["event"] == "train"
    jm.cancel("t")
    rec = jm.wait("t", timeout=60)
    assert rec.state == "cancelled" and rec.returncode == 0
    last_train = read_events(events, "train")[-1]["step"]
    ck = load_checkpoint(tmp_path / "runs" / "t" / "checkpoints" / "latest.pt")
    assert ck.extra["step"] == last_train >= 3  # the step in flight finished, then a checkpoint
    assert read_events(events, "status")[-1]["state"] == "cancelled"

    # resume as a job, with a reachable end this time
    spec_path = tmp_path / "runs" / "t" / "spec.json"
    import json

    spec = json.loads(spec_path.read_text())
    spec["config"]["steps"] = last_train + 2
    spec_path.write_text(json.dumps(spec))
    rec = jm.resume("t")
    assert rec.state in ("running", "finished")
    rec = jm.wait("t", timeout=120)
    assert rec.state == "finished", (tmp_path / "runs" / "t" / "worker.log").read_text()[-3000:]
    states = [e["state"] for e in read_events(events, "status")]
    assert "resumed" in states and states[-1] == "finished"
    assert load_checkpoint(tmp_path / "runs" / "t" / "checkpoints" / "latest.pt").extra["step"] == last_train + 2
