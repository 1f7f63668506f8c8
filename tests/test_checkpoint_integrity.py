"""Checkpoints are what they claim: a content digest is stored and checked; links are never written in place."""

from __future__ import annotations

import hashlib
import io
import os
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch

from fgo_studio.checkpoint import INTEGRITY_SCHEME, content_sha256, load_checkpoint, read_checkpoint, save_checkpoint
from fgo_studio.ema import PolicyEMA
from fgo_studio.errors import CheckpointError
from trainers.train.loop import _link_or_copy

from _policy_helpers import tiny_obs, tiny_policy

ROOT = Path(__file__).resolve().parents[1]


def _save(path, seed=0, step=5):
    policy = tiny_policy("fgo", seed=seed)
    ema = PolicyEMA(policy, policy.cfg.ema)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    extra = {"step": step, "best_val": float("inf"), "optimizer": opt.state_dict(), "rng": {"torch": torch.get_rng_state()}}
    return save_checkpoint(path, policy, ema_model=ema.model, extra=extra), policy


def _data_records(path: Path) -> list[tuple[str, int, int]]:
    """``(name, offset of the first data byte in the file, size)`` of every stored tensor (``archive/data/N``)."""
    data = path.read_bytes()
    out = []
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            if "/data/" in info.filename and info.file_size > 0:
                assert info.compress_type == zipfile.ZIP_STORED  # torch stores, so a byte on disk is a byte of a tensor
                h = info.header_offset
                n, m = struct.unpack("<HH", data[h + 26:h + 30])
                out.append((info.filename, h + 30 + n + m, info.file_size))
    return out


def _flip(path: Path, offset: int) -> None:
    """Flip one byte of the file in place, as bit rot would (the zip's CRC is left stale)."""
    b = bytearray(path.read_bytes())
    b[offset] ^= 0x5A
    path.write_bytes(bytes(b))


def _assert_one_line_corrupt(excinfo, path):
    msg = str(excinfo.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_every_new_checkpoint_carries_a_digest_of_its_content(tmp_path):
    path, _ = _save(tmp_path / "a.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["integrity"]["scheme"] == INTEGRITY_SCHEME and len(raw["integrity"]["sha256"]) == 64
    assert raw["integrity"]["sha256"] == content_sha256(raw)
    assert read_checkpoint(path)["integrity"] == raw["integrity"]  # verified on read
    # the digest is of the content, not of where the tensors live or the dict's insertion order
    moved = {k: raw[k] for k in reversed(list(raw))}
    moved["state_dict"] = {k: v.clone() for k, v in reversed(list(raw["state_dict"].items()))}
    assert content_sha256(moved) == raw["integrity"]["sha256"]
    # ...and any change of a weight, a number or a string changes it
    bumped = dict(raw, state_dict=dict(raw["state_dict"]))
    k = next(iter(bumped["state_dict"]))
    t = bumped["state_dict"][k].clone()
    t.view(-1)[0] = torch.nextafter(t.view(-1)[0], torch.tensor(float("inf")))
    bumped["state_dict"][k] = t
    assert content_sha256(bumped) != content_sha256(raw)
    assert content_sha256(dict(raw, extra={**raw["extra"], "step": 6})) != content_sha256(raw)
    assert content_sha256(dict(raw, extra={**raw["extra"], "step": 5.0})) != content_sha256(raw)  # types count
    assert content_sha256(dict(raw, policy="dp3")) != content_sha256(raw)


def test_a_flipped_byte_in_any_stored_tensor_is_one_clear_error(tmp_path):
    good, _ = _save(tmp_path / "good.pt")
    records = _data_records(good)
    assert len(records) > 20  # weights, EMA weights and RNG state, one record per tensor
    # records spread over the file (first, last, the largest, evenly between), bytes at their start, middle and end
    picks = sorted({0, len(records) - 1, max(range(len(records)), key=lambda i: records[i][2]),
                    *range(0, len(records), max(1, len(records) // 6))})
    for i in picks:
        name, start, size = records[i]
        bad = tmp_path / f"bad_{i}.pt"
        bad.write_bytes(good.read_bytes())
        _flip(bad, start + (0, size // 2, size - 1)[i % 3])
        with pytest.raises(CheckpointError) as excinfo:
            load_checkpoint(bad)
        msg = _assert_one_line_corrupt(excinfo, bad)
        assert "is corrupt: its content does not match the SHA-256 stored when it was written" in msg, (name, msg)
        bad.unlink()
    load_checkpoint(good)  # the original is fine


def test_a_flipped_byte_in_a_rewritten_zip_is_refused_too(tmp_path):
    """The zip rewritten with one byte changed and a fresh, matching CRC: only the digest can tell."""
    good, _ = _save(tmp_path / "good.pt")
    name, _, size = max(_data_records(good), key=lambda r: r[2])  # the largest tensor
    bad = tmp_path / "rezipped.pt"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == name:
                data = bytearray(data)
                data[size // 3] ^= 0x01
                data = bytes(data)
            dst.writestr(info, data)
    try:
        torch.load(bad, weights_only=True)  # torch itself accepts it...
    except Exception as e:  # pragma: no cover - a torch that checks more; then read_checkpoint must still be one line
        with pytest.raises(CheckpointError) as excinfo:
            read_checkpoint(bad)
        _assert_one_line_corrupt(excinfo, bad)
        pytest.skip(f"this torch refuses the rewritten zip itself ({type(e).__name__})")
    with pytest.raises(CheckpointError) as excinfo:  # ...the digest does not
        read_checkpoint(bad)
    assert "does not match the SHA-256" in _assert_one_line_corrupt(excinfo, bad)


def test_a_checkpoint_without_a_digest_loads_as_before(tmp_path):
    path, policy = _save(tmp_path / "new.pt")
    raw = torch.load(path, weights_only=True)
    old = {k: v for k, v in raw.items() if k != "integrity"}  # the layout written before the digest existed
    buf = io.BytesIO()
    torch.save(old, buf)
    (tmp_path / "old.pt").write_bytes(buf.getvalue())
    ck = load_checkpoint(tmp_path / "old.pt", use_ema=False)
    assert "integrity" not in ck.raw and ck.extra["step"] == 5
    obs = tiny_obs(2)
    want = policy.eval().predict_action(obs, generator=torch.Generator().manual_seed(1)).action_pred
    got = ck.policy.predict_action(obs, generator=torch.Generator().manual_seed(1)).action_pred
    torch.testing.assert_close(got, want, atol=0, rtol=0)


def test_a_damaged_or_unknown_digest_entry_is_refused(tmp_path):
    path, _ = _save(tmp_path / "a.pt")
    raw = torch.load(path, weights_only=True)
    torch.save({**raw, "integrity": {"scheme": INTEGRITY_SCHEME, "sha256": "0" * 64}}, tmp_path / "wrong.pt")
    with pytest.raises(CheckpointError, match="does not match the SHA-256"):
        read_checkpoint(tmp_path / "wrong.pt")
    torch.save({**raw, "integrity": "garbage"}, tmp_path / "malformed.pt")
    with pytest.raises(CheckpointError, match="'integrity' entry is malformed"):
        read_checkpoint(tmp_path / "malformed.pt")
    torch.save({**raw, "integrity": {"scheme": "future/9", "sha256": "0" * 64}}, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="scheme 'future/9'"):
        read_checkpoint(tmp_path / "future.pt")


def test_torch_errors_become_one_line(tmp_path):
    good, _ = _save(tmp_path / "good.pt")
    data = good.read_bytes()
    for cut in (len(data) // 3, len(data) - 30):
        (tmp_path / "trunc.pt").write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="corrupt, truncated") as excinfo:
            read_checkpoint(tmp_path / "trunc.pt")
        _assert_one_line_corrupt(excinfo, tmp_path / "trunc.pt")


def test_fgo_studio_eval_exits_2_with_one_line_on_a_damaged_checkpoint(tmp_path):
    good, _ = _save(tmp_path / "ck.pt")
    _, start, size = _data_records(good)[0]
    _flip(good, start + size - 1)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    r = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "eval", str(good), "--episodes", "1",
                        "--out", str(tmp_path / "results.json"), "--threads", "1"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines[-1].startswith("fgo-studio eval: error: checkpoint ") and "does not match the SHA-256" in lines[-1]
    assert str(good) in lines[-1] and "Traceback" not in r.stderr
    assert not (tmp_path / "results.json").exists()


# ----------------------------------------------------------------- best.pt / latest.pt are hard links


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_rewriting_latest_or_best_leaves_the_step_checkpoint_it_pointed_at_untouched(tmp_path):
    ck = tmp_path / "checkpoints"
    s4, _ = _save(ck / "step_0000004.pt", seed=1, step=4)
    s8, _ = _save(ck / "step_0000008.pt", seed=2, step=8)
    latest, best = ck / "latest.pt", ck / "best.pt"
    _link_or_copy(s8, latest)
    _link_or_copy(s8, best)
    if os.stat(latest).st_ino != os.stat(s8).st_ino:  # pragma: no cover - a file system without hard links
        pytest.skip("hard links are not supported here (latest.pt is a copy)")
    before = {p.name: _sha(p) for p in (s4, s8)}
    # what the trainer does next: a new step file, latest.pt re-pointed; and any direct save onto the names
    _link_or_copy(s4, latest)
    assert os.stat(latest).st_ino == os.stat(s4).st_ino and os.stat(best).st_ino == os.stat(s8).st_ino
    save_checkpoint(latest, tiny_policy("dp3", seed=3), extra={"step": 99})
    save_checkpoint(best, tiny_policy("dp3", seed=4), extra={"step": 98})
    assert {p.name: _sha(p) for p in (s4, s8)} == before
    assert read_checkpoint(s4)["extra"]["step"] == 4 and read_checkpoint(s8)["extra"]["step"] == 8
    assert read_checkpoint(latest)["extra"]["step"] == 99 and read_checkpoint(best)["extra"]["step"] == 98
    assert len({os.stat(p).st_ino for p in (s4, s8, latest, best)}) == 4
    # re-linking a name to the file it already is does nothing harmful
    _link_or_copy(s8, best)
    _link_or_copy(s8, best)
    assert os.stat(best).st_ino == os.stat(s8).st_ino and _sha(s8) == before["step_0000008.pt"]
    assert not [p for p in ck.iterdir() if p.name.startswith(".")]  # no temporary names left
