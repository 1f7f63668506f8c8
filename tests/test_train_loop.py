"""Training loop: resume equivalence, run folder contents, events, bad input."""

import json

import pytest
import torch

from fgo_studio.checkpoint import load_checkpoint, read_checkpoint
from fgo_studio.errors import ConfigError, DatasetError, FGOStudioError
from trainers.cancel import CancelToken
from trainers.run_folder import EventReader, read_events
from trainers.synthetic import make_synthetic_store
from trainers.train.loop import train
from trainers.train.config import TrainConfig


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_synthetic_store(tmp_path_factory.mktemp("ds") / "ds.zarr", n_episodes=4, T=30, seed=0)


def tiny(dataset, out, **kw):
    base = dict(dataset=dataset, out=str(out), policy="fgo", steps=8, batch_size=4, down_dims=(16, 32),
                num_inference_steps=2, val_every=4, ckpt_every=4, log_every=2, warmup_steps=2, seed=3,
                grad_clip=1.0, device="cpu")
    return TrainConfig(**{**base, **kw})


def test_resume_ends_where_uninterrupted_run_ends(dataset, tmp_path):
    full = train(tiny(dataset, tmp_path / "full"), progress=False)
    assert full.status == "finished" and full.step == 8
    part = train(tiny(dataset, tmp_path / "part"), stop_at=3, progress=False)  # interrupted mid-interval
    assert part.status == "stopped" and part.step == 3
    res = train(tiny(dataset, tmp_path / "part", resume=True), progress=False)
    assert res.status == "finished" and res.step == 8
    a, b = read_checkpoint(full.latest), read_checkpoint(res.latest)
    for k in a["state_dict"]:
        torch.testing.assert_close(a["state_dict"][k], b["state_dict"][k], atol=1e-6, rtol=1e-5, msg=k)
    for k in a["ema_state_dict"]:
        torch.testing.assert_close(a["ema_state_dict"][k], b["ema_state_dict"][k], atol=1e-6, rtol=1e-5, msg=k)
    assert a["extra"]["lr_scheduler"]["last_epoch"] == b["extra"]["lr_scheduler"]["last_epoch"] == 8
    # the same training losses were seen after the resume point
    la = {e["step"]: e["loss"] for e in read_events(tmp_path / "full" / "events.jsonl", "train")}
    lb = {e["step"]: e["loss"] for e in read_events(tmp_path / "part" / "events.jsonl", "train")}
    for s in (6, 8):
        assert lb[s] == pytest.approx(la[s], rel=1e-5)
    # ...and a different seed gives different weights (the comparison above can fail)
    other = train(tiny(dataset, tmp_path / "other", seed=4, steps=3), progress=False)
    c = read_checkpoint(other.latest)
    k = next(iter(c["state_dict"]))
    assert not torch.allclose(c["state_dict"][k], read_checkpoint(part.latest)["state_dict"][k])


def test_run_folder_events_and_checkpoints(dataset, tmp_path):
    reader = EventReader(tmp_path / "r" / "events.jsonl")
    train(tiny(dataset, tmp_path / "r", policy="dp3"), progress=False)
    evs = reader.read_new()
    kinds = [e["event"] for e in evs]
    assert kinds[0] == "status" and evs[0]["state"] == "started"
    assert evs[-1] == {**evs[-1], "event": "status", "state": "finished", "step": 8}
    train_evs = [e for e in evs if e["event"] == "train"]
    assert [e["step"] for e in train_evs] == [2, 4, 6, 8]
    assert all(e["samples_per_s"] > 0 and e["loss"] > 0 for e in train_evs)
    lrs = [e["lr"] for e in train_evs]
    assert lrs[0] == pytest.approx(1e-4) and lrs[-1] == pytest.approx(0.0, abs=1e-12)  # warm-up 2, cosine to 0
    vals = [e for e in evs if e["event"] == "val"]
    assert [e["step"] for e in vals] == [4, 8]
    ck = tmp_path / "r" / "checkpoints"
    assert {p.name for p in ck.glob("*.pt")} >= {"step_0000004.pt", "step_0000008.pt", "latest.pt", "best.pt"}
    assert not list(ck.glob(".*"))  # no temporary files left
    loaded = load_checkpoint(ck / "latest.pt")
    assert loaded.config.policy == "dp3" and loaded.extra["step"] == 8 and loaded.uses_ema
    best_step = min(vals, key=lambda e: e["val_loss"])["step"]
    assert read_checkpoint(ck / "best.pt")["extra"]["step"] == best_step
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg["train"]["policy"] == "dp3" and cfg["obs_keys"] == ["agent_pos", "object_state"]
    assert reader.read_new() == []


def test_cancel_token_checkpoints_at_current_step(dataset, tmp_path):
    token = CancelToken()
    token.cancel()  # already set: exactly one step runs, then a checkpoint
    res = train(tiny(dataset, tmp_path / "c"), cancel=token, progress=False)
    assert res.status == "cancelled" and res.step == 1
    assert read_checkpoint(res.latest)["extra"]["step"] == 1
    assert read_events(tmp_path / "c" / "events.jsonl", "status")[-1]["state"] == "cancelled"


def test_bad_input_gives_clear_errors(dataset, tmp_path):
    with pytest.raises(ConfigError, match="steps"):
        tiny(dataset, tmp_path / "x", steps=0)
    with pytest.raises(DatasetError, match="no dataset"):
        train(tiny(str(tmp_path / "missing.zarr"), tmp_path / "x"), progress=False)
    with pytest.raises(DatasetError, match="point_cloud"):
        train(tiny(dataset, tmp_path / "y", obs="pointcloud"), progress=False)
    train(tiny(dataset, tmp_path / "z", steps=1), progress=False)
    with pytest.raises(ConfigError, match="--resume"):
        train(tiny(dataset, tmp_path / "z", steps=1), progress=False)
    with pytest.raises(FGOStudioError, match="different policy config"):
        train(tiny(dataset, tmp_path / "z", steps=2, policy="dp3", resume=True), progress=False)


def test_in_training_evaluation_logs_eval_events(dataset, tmp_path):
    res = train(tiny(dataset, tmp_path / "e", steps=4, eval_every=2, eval_episodes=1, eval_max_steps=8, threads=1),
                progress=False)
    assert res.status == "finished"
    evals = read_events(tmp_path / "e" / "events.jsonl", "eval")
    assert [e["step"] for e in evals] == [2, 4]
    for e in evals:
        assert e["n_episodes"] == 1 and e["aggregate"]["success_rate"]["mean"] == 0.0
        assert e["aggregate"]["atv"]["mean"] > 0 and e["aggregate"]["latency_ms"]["mean"] > 0
