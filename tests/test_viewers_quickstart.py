"""The Quickstart's logic with a tiny budget: a real Lift dataset and two real trainings (in-process,
a few steps), read back as the Train tab reads its jobs: the estimate from measured speeds, the
closing summary, the checkpoints kept and the disk taken."""

from __future__ import annotations

import time

import pytest

from fgo_studio.errors import ConfigError


def test_plan_budget_estimate_and_refusals():
    from trainers.train.config import TrainConfig
    from viewers.panels.quickstart import DEFAULT_SPEED, QuickstartPlan

    plan = QuickstartPlan()
    assert (plan.episodes, plan.steps, plan.batch_size) == (10, 800, 32)
    assert 300 < plan.estimate_s(DEFAULT_SPEED) <= 600, "the default Quickstart must fit in 10 minutes at the measured speed"
    # twice the steps cost twice the training time
    longer = QuickstartPlan(steps=1600)
    train_s = sum(DEFAULT_SPEED.step_at(p, 32) for p in ("dp3", "fgo")) * 800
    assert longer.estimate_s() - plan.estimate_s() == pytest.approx(train_s)
    cfg = TrainConfig.from_dict({**plan.train_config("fgo", "data/x.zarr"), "out": "."})
    assert cfg.keep_checkpoints == 2 and cfg.eval_every == 800 and cfg.batch_size == 32 and cfg.obs == "lowdim"
    for bad in ({"episodes": 0}, {"steps": -3}, {"keep_checkpoints": 0}):
        with pytest.raises(ConfigError, match="Quickstart"):
            QuickstartPlan(**bad)


def test_number_fields_refuse_instead_of_clamping():
    from viewers.widgets.numbers import checked_float, checked_int

    assert checked_int("20", "Episodes", 1, 1000) == 20 and checked_int(3.0, "Episodes", 1) == 3
    for bad in (-3, 0, 1001, 2.5, "x", float("nan")):
        with pytest.raises(ConfigError, match=r"Episodes must be a whole number from 1 to 1000, got"):
            checked_int(bad, "Episodes", 1, 1000)
    with pytest.raises(ConfigError, match=">= 0"):
        checked_float(-0.1, "p_base", 0)


def _train(plan, policy, dataset, out):
    from trainers.train.config import TrainConfig
    from trainers.train.loop import train

    cfg = TrainConfig.from_dict({**plan.train_config(policy, str(dataset)), "out": str(out), "eval_max_steps": 5})
    return train(cfg, progress=False)


def test_tiny_quickstart_estimate_summary_retention_and_disk(tmp_path):
    from fgo_studio.data.generate import generate_dataset
    from trainers.jobs.manager import JobRecord
    from fgo_studio.atomic import atomic_write_json as write_json
    from trainers.train.retention import step_files
    from viewers.panels.quickstart import DEFAULT_SPEED, QuickstartPlan, disk_bytes, estimate_markdown, progress, summary_markdown
    from viewers.studio.jobs_view import JobTrack

    stamp = "20261218-000000"
    plan = QuickstartPlan(episodes=2, steps=6, batch_size=4, keep_checkpoints=1, eval_episodes=1)
    runs, data = tmp_path / "runs", tmp_path / "data" / f"quickstart-{stamp}.zarr"
    ids = {k: f"qs-{stamp}-{k}" for k in ("data", "dp3", "fgo")}
    for k in ids:
        (runs / ids[k]).mkdir(parents=True)
    write_json(runs / ids["data"] / "spec.json", plan.generate_spec(data))
    t0 = time.time()
    recs = {ids["data"]: JobRecord(id=ids["data"], kind="generate", state="running", created=t0, started=t0,
                                   run_dir=str(runs / ids["data"]))}
    tracks = {ids["data"]: JobTrack(runs / ids["data"], "generate")}

    # before anything ran: the default speeds, the whole plan left
    prog = progress(stamp, recs, tracks, base=DEFAULT_SPEED, now=t0)
    assert not prog.done and prog.left_s == pytest.approx(plan.estimate_s(DEFAULT_SPEED) - DEFAULT_SPEED.job_start_s)

    generate_dataset("lift", plan.episodes, noise="human", seed=0, out=data, obs_mode="lowdim", progress=False)
    recs[ids["data"]].state, recs[ids["data"]].ended = "finished", time.time()
    for p in ("dp3", "fgo"):
        r = recs[ids[p]] = JobRecord(id=ids[p], kind="train", state="running", created=time.time(), started=time.time(),
                                     run_dir=str(runs / ids[p]))
        write_json(runs / ids[p] / "spec.json", {"config": plan.train_config(p, str(data))})
        tracks[ids[p]] = JobTrack(runs / ids[p], "train")
        if p == "fgo":  # mid-way: DP3 done, FGO queued -> FGO's time from DP3's measured step time
            recs[ids["fgo"]].state = "queued"
            for t in tracks.values():
                t.update()
            mid = progress(stamp, recs, tracks)
            assert mid.speed.step_s["dp3"] != DEFAULT_SPEED.step_at("dp3", plan.batch_size), "the estimate must use the measured step time"
            assert mid.speed.episode_s != DEFAULT_SPEED.episode_s
            assert mid.left_s == pytest.approx(plan._train_s("fgo", plan.steps, mid.speed))
            assert "left" in estimate_markdown(mid) and "measured by this Quickstart" in estimate_markdown(mid)
            r.state = "running"
        _train(plan, p, data, runs / ids[p])
        r.state, r.ended = "finished", time.time()

    for t in tracks.values():
        t.update()
    prog = progress(stamp, recs, tracks)
    assert prog.done and prog.left_s == 0.0 and set(prog.checkpoints) == {"dp3", "fgo"}
    assert set(prog.success) == {"dp3", "fgo"} and all(0.0 <= v <= 1.0 for v in prog.success.values())
    text = summary_markdown(prog, tmp_path)
    assert text.startswith(f"Quickstart **{stamp}** finished in ") and "Open **Inspect**" in text
    assert "**DP3** success" in text and "**FGO** success" in text and "qs-20261218-000000-fgo/checkpoints/latest.pt" in text
    # retention: ckpt_every = 3 -> steps 3 and 6 written; keep 1 -> step 12 (latest) and best's file
    for p in ("dp3", "fgo"):
        ck = runs / ids[p] / "checkpoints"
        kept = step_files(ck)
        assert kept[-1].name == "step_0000006.pt" and len(kept) <= 2
        assert (ck / "latest.pt").samefile(kept[-1]) and any((ck / "best.pt").samefile(f) for f in kept)
    # disk: each inode once (latest/best are hard links); a training's folder is mostly its kept checkpoints
    naive = sum(f.stat().st_size for f in tmp_path.rglob("*") if f.is_file() and "data" not in f.relative_to(tmp_path).parts[:1])
    assert prog.disk == disk_bytes([data, *(runs / i for i in ids.values())])
    assert 0 < prog.disk < naive + disk_bytes([data])
    assert prog.disk >= sum(f.stat().st_size for p in ("dp3", "fgo") for f in step_files(runs / ids[p] / "checkpoints"))
    assert "disk " in text
