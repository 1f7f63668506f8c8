"""Paths a browser client types stay inside the workspace (viewers.studio.paths), helper and panels:
relative paths start at the workspace (or its data/ / runs/), `..` and symlinks out are refused with
one message that is the same whether the target exists, checkpoints must look like checkpoints.
The panels are driven in-process on a real studio (no browser)."""

from __future__ import annotations

import logging
import os
import shutil
import zipfile
from pathlib import Path

import pytest

from fgo_studio.errors import CheckpointError, ConfigError, DatasetError
from tests._data_helpers import ATTRS

DATA = Path(__file__).parent / "data"
TINY_CKPT = next(iter(sorted(DATA.glob("dp3_tiny_*.pt"))))


@pytest.fixture()
def ws(tmp_path):
    root = tmp_path / "ws"
    (root / "data" / "lift.zarr").mkdir(parents=True)
    (root / "runs" / "r1" / "checkpoints").mkdir(parents=True)
    shutil.copy(TINY_CKPT, root / "runs" / "r1" / "checkpoints" / "latest.pt")
    (tmp_path / "outside.zarr").mkdir()
    (tmp_path / "secret.pt").write_bytes(b"not yours")
    return root


def _outside_message(fn, ws, typed) -> str:
    from viewers.studio.paths import OutsideWorkspace

    with pytest.raises(OutsideWorkspace) as exc:
        fn(ws, typed)
    msg = str(exc.value)
    assert "outside the workspace" in msg and "\n" not in msg
    return msg.replace(repr(str(typed)), "<typed>")


def test_relative_paths_start_at_the_workspace(ws, monkeypatch):
    from viewers.studio.paths import client_checkpoint, client_dataset, client_new_dataset, client_path

    monkeypatch.chdir(ws.parent)  # not the cwd: a relative path means the workspace
    real = os.path.realpath(ws)
    for typed in ("lift.zarr", "data/lift.zarr", str(ws / "data" / "lift.zarr"), "data/../data/lift.zarr"):
        assert str(client_dataset(ws, typed)) == f"{real}/data/lift.zarr", typed
    assert str(client_new_dataset(ws, "teleop.zarr")) == f"{real}/data/teleop.zarr"  # a bare new name goes to data/
    assert str(client_new_dataset(ws, "data/teleop.zarr")) == f"{real}/data/teleop.zarr"
    assert str(client_path(ws, "traces/a.rrd")) == f"{real}/traces/a.rrd"
    for typed in ("r1/checkpoints/latest.pt", "runs/r1/checkpoints/latest.pt"):
        assert str(client_checkpoint(ws, typed)) == f"{real}/runs/r1/checkpoints/latest.pt"
    with pytest.raises(DatasetError, match="no dataset at 'nope.zarr'"):
        client_dataset(ws, "nope.zarr")
    with pytest.raises(ConfigError, match="no dataset given"):
        client_dataset(ws, "  ")


def test_outside_is_refused_alike_whether_it_exists_or_not(ws):
    from viewers.studio.paths import client_checkpoint, client_dataset, client_output

    (ws / "data" / "escape.zarr").symlink_to(ws.parent / "outside.zarr")  # a symlink out of the workspace
    (ws / "runs" / "link.pt").symlink_to(ws.parent / "secret.pt")
    msgs = {_outside_message(client_dataset, ws, t) for t in (
        "../outside.zarr", "../does-not-exist.zarr", str(ws.parent / "outside.zarr"), "/etc", "/no/such/dir",
        "data/escape.zarr", "escape.zarr", "data/../../outside.zarr", "~/../")}
    assert len(msgs) == 1, msgs  # exists or not: the same words
    ck = {_outside_message(client_checkpoint, ws, t) for t in ("/etc/passwd", "/etc/nope", "../secret.pt", "runs/link.pt")}
    assert len(ck) == 1, ck
    out = {_outside_message(lambda w, t: client_output(w, t, ".rrd"), ws, t)
           for t in ("../outside_ws/../evil_trace.rrd", "/tmp/evil.rrd", "traces/../../evil.rrd")}
    assert len(out) == 1, out
    assert not (ws.parent / "evil_trace.rrd").exists() and not (ws.parent / "outside_ws").exists()
    # what the studio was started with (--dataset) stays allowed
    assert client_dataset(ws, str(ws.parent / "outside.zarr"), allowed=(str(ws.parent / "outside.zarr"),)).name == "outside.zarr"


def test_only_files_that_look_like_checkpoints_load(ws):
    from viewers.studio.paths import client_checkpoint, client_output, looks_like_checkpoint

    (ws / "runs" / "text.pt").write_text("root:x:0:0:root:/root:/bin/bash\n")
    with zipfile.ZipFile(ws / "runs" / "other.pt", "w") as z:
        z.writestr("payload.txt", "a zip, not torch.save's")
    shutil.copy(TINY_CKPT, ws / "runs" / "weights.bin")
    for name in ("text.pt", "other.pt", "weights.bin"):
        assert not looks_like_checkpoint(ws / "runs" / name)
        with pytest.raises(CheckpointError, match="is not a checkpoint"):
            client_checkpoint(ws, f"runs/{name}")
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        client_checkpoint(ws, "runs")  # a folder
    assert looks_like_checkpoint(TINY_CKPT)
    with pytest.raises(ConfigError, match=r"must end in \.rrd"):
        client_output(ws, "traces/a.txt", ".rrd")
    p = client_output(ws, "traces/deep/a.rrd", ".rrd")
    assert p.parent.is_dir() and not p.exists()


# --- the panels, in-process on a real studio -------------------------------------------------------
@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from viewers.studio.app import StudioApp

    studio = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path_factory.mktemp("workspace"))
    try:
        yield studio
    finally:
        studio.close()


@pytest.fixture(scope="module")
def lift_dataset(app):
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.sim import make_expert, record_episode

    ep, _ = app.worker.submit(lambda: record_episode(app.env, make_expert("lift"), render=False, seed=5, max_steps=8)).result(timeout=120)
    path = app.ctx.data_dir / "tiny.zarr"
    attrs = {**ATTRS, "source": "scripted"}
    with ReplayStore.create(path, attrs) as store:
        store.append_episode(ep)
    outside = app.ctx.workspace.parent / "outside.zarr"
    if not outside.exists():
        shutil.copytree(path, outside)
    return path, outside


def _error(fut, panel) -> str:
    assert fut.exception(timeout=60) is not None
    return panel.last_error


def test_replay_opens_workspace_relative_paths_and_refuses_outside(app, lift_dataset, caplog):
    path, outside = lift_dataset
    replay = app.replay
    for typed in ("tiny.zarr", "data/tiny.zarr"):
        replay.last_error = None
        replay.submit(replay.open_typed, typed).result(timeout=60)
        assert replay.last_error is None and replay.store is not None and os.path.realpath(replay.store.path) == os.path.realpath(path)
    with caplog.at_level(logging.DEBUG):
        msgs = [_error(replay.submit(replay.open_typed, t), replay) for t in (str(outside), "../outside.zarr", "../nothing-here.zarr")]
    assert all("outside the workspace" in m and "zarr group" not in m and "does not exist" not in m for m in msgs), msgs
    assert os.path.realpath(replay.store.path) == os.path.realpath(path)  # a refused path leaves the open dataset as it was
    # one line in the terminal (a warning), the traceback only at debug level (studio.log)
    warned = [r for r in caplog.records if r.levelno >= logging.WARNING and "outside the workspace" in r.getMessage()]
    assert len(warned) == 3 and all(r.exc_info is None and "\n" not in r.getMessage() for r in warned)
    assert any(r.exc_info for r in caplog.records if r.levelno == logging.DEBUG)


def test_record_creates_datasets_only_inside(app):
    rec = app.panel("Record")
    msg = _error(rec.submit(rec.open, "gizmo", "../made-outside.zarr", 0), rec)
    assert "outside the workspace" in msg and not (app.ctx.workspace.parent / "made-outside.zarr").exists()
    assert rec.session is None


def test_inspect_checkpoints_dataset_and_save_stay_inside(app, lift_dataset):
    ins = app.panel("Inspect")
    ws = app.ctx.workspace
    (ws / "runs").mkdir(exist_ok=True)
    (ws / "runs" / "fake.pt").write_text("not a checkpoint")
    assert "outside the workspace" in _error(ins.add_checkpoint("/etc/passwd"), ins)
    assert "is not a checkpoint" in _error(ins.add_checkpoint("runs/fake.pt"), ins)
    assert ins.extras == []
    base = dict(dp3=None, fgo=None, source="dataset", dataset="tiny.zarr", episode=0, frame=0, seed=0)
    assert "outside the workspace" in _error(ins.request(**{**base, "dp3": "/etc/passwd"}), ins)
    assert "outside the workspace" in _error(ins.request(**{**base, "dataset": str(lift_dataset[1])}), ins)
    for typed in ("../evil_trace.rrd", str(ws.parent / "outside_ws" / ".." / "evil_trace.rrd")):
        assert "outside the workspace" in _error(ins.compute(ins.save, typed), ins)
    assert not (ws.parent / "evil_trace.rrd").exists()
    assert "must end in .rrd" in _error(ins.compute(ins.save, "traces/x.txt"), ins)


def test_train_and_evaluate_forms(app, lift_dataset):
    train, ev = app.panel("Train"), app.panel("Evaluate")
    # a bare dataset name resolves into data/: the path check passes and the config's own check speaks
    with pytest.raises(ConfigError, match="steps must be >= 1"):
        train.start_training({**train.form_config(), "dataset": "tiny.zarr", "steps": 0})
    with pytest.raises(ConfigError, match="outside the workspace"):
        train.start_training({**train.form_config(), "dataset": "../outside.zarr"})
    with pytest.raises(ConfigError, match="outside the workspace"):
        ev.start_evaluation(["/etc/passwd"], 1, 0, ["none"])
    (app.ctx.workspace / "runs").mkdir(exist_ok=True)
    (app.ctx.workspace / "runs" / "fake.pt").write_text("x")
    with pytest.raises(CheckpointError, match="is not a checkpoint"):
        ev.start_evaluation(["runs/fake.pt"], 1, 0, ["none"])
