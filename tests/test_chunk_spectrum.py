"""``fgo-studio experiment spectrum``: DCT energy of sampled chunks against the demonstrations'."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import scipy.fft
import torch

from _policy_helpers import TINY_NET
from fgo_studio.checkpoint import load_checkpoint, save_checkpoint
from fgo_studio.cli import main as cli_main
from fgo_studio.config import make_policy_config
from fgo_studio.data.store import ReplayStore
from fgo_studio.data.windows import WindowDataset
from fgo_studio.errors import ConfigError
from fgo_studio.policies import make_policy
from trainers.experiments.spectrum import band_share, chunk_energy, sampled_chunks
from trainers.synthetic import make_synthetic_store

OBS = {"agent_pos": (16,), "object_state": (10,)}


def test_energy_is_the_orthonormal_dct_of_the_z_scores():
    rng = np.random.default_rng(0)
    chunks = rng.standard_normal((5, 16, 3)) * [1.0, 2.0, 3.0] + [0.5, -1.0, 2.0]
    mean, std = np.array([0.5, -1.0, 2.0]), np.array([1.0, 2.0, 3.0])
    z = (chunks - mean) / std
    want = (scipy.fft.dct(z, axis=1, norm="ortho") ** 2).sum(-1).mean(0)
    np.testing.assert_allclose(chunk_energy(chunks, mean, std), want, rtol=1e-10)
    # Parseval: the coefficients' energy is the chunk's own
    np.testing.assert_allclose(chunk_energy(chunks, mean, std).sum(), (z ** 2).sum((1, 2)).mean(), rtol=1e-10)
    np.testing.assert_allclose(chunk_energy(chunks, mean, std, dims=(1,)), (scipy.fft.dct(z[..., 1], axis=1, norm="ortho") ** 2).mean(0))


def test_a_cosine_puts_its_energy_at_its_coefficient_and_the_shares_follow():
    n = np.arange(16)
    c5 = np.cos(np.pi * (n + 0.5) * 5 / 16)[None, :, None]  # DCT-II basis vector 5
    e = chunk_energy(c5, np.zeros(1), np.ones(1))
    assert int(np.argmax(e)) == 5 and e[5] == pytest.approx(8.0) and e.sum() == pytest.approx(8.0)
    assert band_share(e, 5) == pytest.approx(1.0) and band_share(e, 6) == pytest.approx(0.0, abs=1e-12)
    assert band_share(np.array([3.0, 1.0, 1.0, 2.0]), 2) == pytest.approx(0.75)  # coefficient 0 left out
    with pytest.raises(ConfigError, match=r"cut-off must be in 1\.\.4, got 0"):
        band_share(np.ones(4), 0)
    with pytest.raises(ConfigError, match=r"\(B, N, D\)"):
        chunk_energy(np.ones((16, 3)), np.zeros(3), np.ones(3))


def _tiny_checkpoint(tmp_path, policy: str, seed: int) -> str:
    torch.manual_seed(seed)
    cfg = dataclasses.replace(make_policy_config(policy, OBS, action_dim=10, preset="cpu-small"), network=TINY_NET)
    p = make_policy(cfg)
    p.set_normalizer_stats({"action": {"min": -np.ones(10), "max": 2 * np.ones(10)},
                            "agent_pos": {"min": -3 * np.ones(16), "max": 3 * np.ones(16)},
                            "object_state": {"min": -np.ones(10), "max": np.ones(10)}})
    return str(save_checkpoint(tmp_path / f"{policy}.pt", p))


def test_command_spectra_match_the_windows_and_the_sampled_chunks(tmp_path, capsys):
    data = make_synthetic_store(tmp_path / "d.zarr", n_episodes=3, T=40, seed=1)
    dp3, fgo = _tiny_checkpoint(tmp_path, "dp3", 0), _tiny_checkpoint(tmp_path, "fgo", 1)
    out = tmp_path / "spec.json"
    rc = cli_main(["experiment", "spectrum", "--dataset", data, "--checkpoints", dp3, fgo, "--windows", "10",
                   "--sample-f-base", "16", "--seed", "7", "--batch", "4", "--threads", "1", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    result = json.loads(printed.strip().splitlines()[-1])
    assert json.loads(out.read_text()) == result
    assert [r["name"] for r in result["rows"]] == ["demonstrations", dp3, fgo, f"{fgo} (f_base = 16)"]
    assert "| demonstrations |" in printed and "share at >= 4" in printed and result["windows"] == 10

    # the same windows and noise, recomputed from the public pieces
    store = ReplayStore.open(data)
    ds = WindowDataset(store, ["agent_pos", "object_state"], 16, 2, 8)
    acts = store.read("action").astype(np.float32)
    store.close()
    idx = np.unique(np.linspace(0, len(ds) - 1, 10).round().astype(int))
    items = [ds[int(i)] for i in idx]
    mean, std = acts.mean(0), acts.std(0) + 1e-8
    demos = chunk_energy(np.stack([it["action"] for it in items]), mean, std)
    np.testing.assert_allclose(result["rows"][0]["energy"], demos, atol=1e-5)
    obs = {k: np.stack([it["obs"][k] for it in items]) for k in ("agent_pos", "object_state")}
    e_dp3 = chunk_energy(sampled_chunks(load_checkpoint(dp3).policy, obs, 7, 4), mean, std)
    np.testing.assert_allclose(result["rows"][1]["energy"], e_dp3, rtol=1e-4, atol=1e-5)
    assert result["rows"][1]["shares"]["4"] == pytest.approx(band_share(e_dp3, 4), rel=1e-4)
    # an untrained network's chunks are not the demonstrations' (the rows really are sampled)
    assert not np.allclose(result["rows"][1]["energy"], result["rows"][0]["energy"], rtol=0.05)
    # f_base = N samples FGO differently from its own schedule
    assert not np.allclose(result["rows"][2]["energy"], result["rows"][3]["energy"], rtol=1e-6)


def test_bad_input_gets_one_clear_line(tmp_path, capsys):
    data = make_synthetic_store(tmp_path / "d.zarr", n_episodes=2, T=30, seed=2)
    dp3 = _tiny_checkpoint(tmp_path, "dp3", 0)
    cases = [
        (["--dataset", data, "--checkpoints", dp3, "--sample-f-base", "16"], "--sample-f-base applies to checkpoints of methods with a cut-off"),
        (["--dataset", str(tmp_path / "none.zarr"), "--checkpoints", dp3], "does not exist; expected a zarr dataset folder"),
        (["--dataset", data, "--checkpoints", dp3, "--dims", "10"], r"--dims must be action dimensions 0..9, got [10]"),
        (["--dataset", data, "--checkpoints", str(tmp_path / "missing.pt")], "missing.pt"),
    ]
    for argv, message in cases:
        assert cli_main(["experiment", "spectrum", *argv, "--threads", "1"]) == 2
        assert message in capsys.readouterr().err
