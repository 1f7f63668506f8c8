"""Checkpoints round-trip with no other file; corrupt or foreign files are refused clearly."""

import json

import pytest
import torch

from fgo_studio.checkpoint import FORMAT, load_checkpoint, save_checkpoint
from fgo_studio.ema import PolicyEMA
from fgo_studio.errors import CheckpointError

from _policy_helpers import tiny_batch, tiny_obs, tiny_policy


def _trained(name="fgo"):
    policy = tiny_policy(name)
    ema = PolicyEMA(policy, policy.cfg.ema)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-2)
    for _ in range(5):
        loss = policy.compute_loss(tiny_batch(4), generator=torch.Generator().manual_seed(0))
        opt.zero_grad(); loss.backward(); opt.step()
        ema.step(policy)
    return policy, ema


@pytest.mark.parametrize("name", ["dp3", "fgo"])
def test_round_trip(tmp_path, name):
    policy, ema = _trained(name)
    path = save_checkpoint(tmp_path / "ck" / "latest.pt", policy, ema_model=ema.model, extra={"step": 5, "note": "x"})
    assert not list(path.parent.glob(".*.tmp"))  # no temporary file left behind
    ck = load_checkpoint(path)
    assert ck.config == policy.cfg and ck.extra == {"step": 5, "note": "x"} and ck.uses_ema
    obs = tiny_obs(2)
    want = ema.model.predict_action(obs, generator=torch.Generator().manual_seed(1)).action_pred
    got = ck.policy.predict_action(obs, generator=torch.Generator().manual_seed(1)).action_pred
    torch.testing.assert_close(got, want, atol=0, rtol=0)
    raw_policy = load_checkpoint(path, use_ema=False).policy
    for (k, a), b in zip(policy.state_dict().items(), raw_policy.state_dict().values()):
        assert torch.equal(a, b), k
    # EMA differs from the raw weights after a few steps (decay > 0 from step 2 on)
    assert any(not torch.equal(a, b) for a, b in zip(policy.parameters(), ema.model.parameters()))
    assert ck.raw["normalizer"]["action"]["max"] == [2.0] * 4
    assert ck.raw["versions"]["torch"] == torch.__version__


def test_ema_state_round_trip():
    policy, ema = _trained("dp3")
    again = PolicyEMA(tiny_policy("dp3", seed=9))
    again.load_state_dict(ema.state_dict(), buffers_from=policy)
    assert again.optimization_step == ema.optimization_step == 5
    for a, b in zip(ema.model.parameters(), again.model.parameters()):
        assert torch.equal(a, b)


def test_corrupt_and_foreign_files_are_refused(tmp_path):
    policy, _ = _trained("fgo")
    good = save_checkpoint(tmp_path / "good.pt", policy)
    data = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt, truncated"):
        load_checkpoint(tmp_path / "trunc.pt")
    (tmp_path / "noise.pt").write_bytes(b"\x00garbage" * 100)
    with pytest.raises(CheckpointError, match="corrupt, truncated"):
        load_checkpoint(tmp_path / "noise.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match=f"expected format '{FORMAT}'"):
        load_checkpoint(tmp_path / "foreign.pt")
    raw = torch.load(good, weights_only=True)
    torch.save({**raw, "format_version": 99}, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="format version 99"):
        load_checkpoint(tmp_path / "future.pt")
    cfg = json.loads(raw["config"])
    cfg["network"]["down_dims"] = [8, 16]
    edited = {k: v for k, v in raw.items() if k != "integrity"}  # hand-edited: no digest (an old-style file)
    torch.save({**edited, "config": json.dumps(cfg)}, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="weights do not match") as mismatch:
        load_checkpoint(tmp_path / "mismatch.pt")
    assert "\n" not in str(mismatch.value)  # one line (issue #26: it spanned 3)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
