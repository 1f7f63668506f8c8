"""Weights-only checkpoints (``*.weights.pt``): written by every training beside latest.pt/best.pt,
loaded like any checkpoint, no optimiser state, the same predictions, smaller, digest-checked."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest
import torch

from fgo_studio.checkpoint import export_weights, is_weights_only, load_checkpoint, read_checkpoint, weights_path
from fgo_studio.errors import CheckpointError
from trainers.synthetic import make_synthetic_store
from trainers.train.config import TrainConfig
from trainers.train.loop import train


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny DP3 training: 8 steps, a checkpoint every 4 with validation, so best may be an early step."""
    tmp = tmp_path_factory.mktemp("wo")
    ds = make_synthetic_store(tmp / "ds.zarr", n_episodes=4, T=30, seed=0)
    cfg = TrainConfig(dataset=ds, out=str(tmp / "r"), policy="dp3", steps=8, batch_size=4, down_dims=(16, 32),
                      num_inference_steps=2, val_every=4, ckpt_every=4, log_every=4, warmup_steps=2, seed=3, device="cpu")
    train(cfg, progress=False)
    return tmp / "r" / "checkpoints"


def _obs(cfg, batch=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {k: torch.rand(batch, cfg.n_obs_steps, *shape, generator=g) * 2 - 1 for k, shape in cfg.obs_shapes}


def test_weights_path_names():
    assert weights_path("runs/a/checkpoints/best.pt") == Path("runs/a/checkpoints/best.weights.pt")
    assert weights_path("x/step_0000800.pt").name == "step_0000800.weights.pt"
    assert weights_path("x/best.weights.pt").name == "best.weights.pt"  # idempotent


def test_training_writes_weights_only_files_beside_the_resumable_ones(run):
    for name in ("latest", "best"):
        full, light = run / f"{name}.pt", run / f"{name}.weights.pt"
        raw_full, raw = read_checkpoint(full), read_checkpoint(light)  # the digest is checked here
        assert is_weights_only(raw) and not is_weights_only(raw_full)
        assert raw["ema_state_dict"] is None and raw["integrity"]["sha256"]
        assert not {"optimizer", "lr_scheduler", "rng", "ema"} & set(raw["extra"])
        assert raw["extra"]["step"] == raw_full["extra"]["step"] and raw["extra"]["weights"] == "ema"
        assert raw["extra"]["source_sha256"] == raw_full["integrity"]["sha256"]
        for k, v in raw_full["ema_state_dict"].items():  # the EMA weights, bit for bit
            assert torch.equal(raw["state_dict"][k], v), k
        assert raw["normalizer"] == raw_full["normalizer"] and raw["config"] == raw_full["config"]
        # live weights + EMA + AdamW's two moments vs the EMA weights alone: well under half
        assert light.stat().st_size < 0.4 * full.stat().st_size
    # best.weights.pt belongs to best.pt's step (not necessarily the last one)
    assert read_checkpoint(run / "best.weights.pt")["extra"]["step"] == read_checkpoint(run / "best.pt")["extra"]["step"]
    assert not [p for p in run.iterdir() if p.name.startswith(".")]  # no temporary names left


def test_same_predictions_as_the_full_checkpoint(run):
    full, light = load_checkpoint(run / "latest.pt"), load_checkpoint(run / "latest.weights.pt")
    assert light.config == full.config and light.uses_ema and full.uses_ema and light.extra["step"] == 8
    obs = _obs(full.config)
    want = full.policy.predict_action(obs, generator=torch.Generator().manual_seed(1)).action_pred
    got = light.policy.predict_action(obs, generator=torch.Generator().manual_seed(1)).action_pred
    torch.testing.assert_close(got, want, atol=0, rtol=0)
    # and the live weights give something else (so the comparison above can fail)
    live = load_checkpoint(run / "latest.pt", use_ema=False).policy
    other = live.predict_action(obs, generator=torch.Generator().manual_seed(1)).action_pred
    assert not torch.equal(other, want)


def test_a_flipped_byte_is_refused_like_any_checkpoint(run, tmp_path):
    bad = tmp_path / "bad.weights.pt"
    bad.write_bytes((run / "latest.weights.pt").read_bytes())
    data = bytearray(bad.read_bytes())
    with zipfile.ZipFile(bad) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    h = info.header_offset
    n, m = int.from_bytes(data[h + 26:h + 28], "little"), int.from_bytes(data[h + 28:h + 30], "little")
    data[h + 30 + n + m + info.file_size // 2] ^= 0x5A
    bad.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="does not match the SHA-256") as e:
        load_checkpoint(bad)
    assert "\n" not in str(e.value) and str(bad) in str(e.value)


def test_export_matches_what_training_wrote_and_the_cli_takes_a_run_folder(run, tmp_path, capsys):
    out = export_weights(run / "latest.pt", tmp_path / "x.pt")
    a, b = read_checkpoint(out), read_checkpoint(run / "latest.weights.pt")
    assert a["extra"] == {**b["extra"], "source": "latest.pt"} and a["config"] == b["config"]
    assert a["state_dict"].keys() == b["state_dict"].keys()
    assert all(torch.equal(a["state_dict"][k], v) for k, v in b["state_dict"].items())
    with pytest.raises(Exception, match="is the checkpoint being exported"):
        export_weights(out, out)
    again = read_checkpoint(export_weights(out, tmp_path / "again.pt"))  # a weights-only file re-exported: still EMA
    assert again["extra"]["weights"] == "ema" and again["extra"]["step"] == 8
    # the CLI front door in-process (entry point checkpoint.export): a run folder stands for its best.pt
    from fgo_studio.cli import main

    assert main(["checkpoint", "export", str(run.parent), "--out", str(tmp_path / "shared.pt")]) == 0
    shared = read_checkpoint(tmp_path / "shared.pt")
    assert is_weights_only(shared) and shared["extra"]["source"] == "best.pt"
    assert "shared.pt" in capsys.readouterr().out
    assert main(["checkpoint", "export", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fgo-studio checkpoint export: error: ") and "does not exist" in err[0]
