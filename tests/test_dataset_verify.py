"""Data that cannot rot silently: `fgo-studio dataset verify` (and `info --check`) on a tiny dataset
corrupted each way the probe of issue 26 found (a deleted, a truncated and a garbage chunk, NaN/inf
actions and states, a shortened episode_ends entry), the open that refuses missing chunks (train,
log and append use it), the append that never rewrites a chunk it could not read, and a read-only
folder. Through the real front door (`fgo_studio.cli.main`), in-process."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

from fgo_studio.errors import DatasetError
from tests._data_helpers import ATTRS, synthetic_episode

T, N_EP = 12, 3  # 36 steps: one action chunk (0.0), point clouds in chunks of 10 steps (0.0.0 ... 3.0.0)


def make(tmp_path: Path, name: str = "ds.zarr") -> Path:
    from fgo_studio.data.store import ReplayStore

    path = tmp_path / name
    with ReplayStore.create(path, ATTRS) as store:
        for i in range(N_EP):
            store.append_episode(synthetic_episode(i, T))
    return path


def snapshot(path: Path) -> dict[str, str]:
    """``{relative file: sha256}`` of every file under ``path`` but the lock file."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file() and p.name != ".lock"}


def cli(capsys, *argv: str) -> tuple[int, list[str]]:
    from fgo_studio.cli import main

    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, [ln for ln in (cap.out + cap.err).splitlines() if ln.strip()]


def problems(capsys, path: Path) -> list[str]:
    rc, lines = cli(capsys, "dataset", "verify", str(path))
    assert rc == 2, lines
    assert f"{len(lines) - 1} problem(s) found" in lines[-1], lines
    return lines[:-1]


def test_a_sound_dataset_verifies(tmp_path, capsys):
    path = make(tmp_path)
    rc, lines = cli(capsys, "dataset", "verify", str(path))
    assert rc == 0 and lines == [f"{path}: ok ({N_EP} episodes, {N_EP * T} steps, 4 arrays, 7 chunks read)"], lines
    rc, lines = cli(capsys, "dataset", "info", str(path), "--check")
    assert rc == 0 and lines[-1].endswith("7 chunks read)")


def test_a_missing_chunk_is_found_refused_on_open_and_never_appended_over(tmp_path, capsys):
    from fgo_studio.data.store import ReplayStore

    path = make(tmp_path)
    os.remove(path / "data" / "action" / "0.0")
    os.remove(path / "data" / "point_cloud_front" / "2.0.0")
    lines = problems(capsys, path)
    assert len(lines) == 2, lines
    assert "'data/action' chunk 0.0 (steps 0-35, episodes 0-2) is missing" in lines[0]
    assert "'data/point_cloud_front' chunk 2.0.0 (steps 20-29, episodes 1-2) is missing" in lines[1]
    before = snapshot(path)
    for mode in ("r", "a"):  # training and logging read with "r"; generate and record append with "a"
        with pytest.raises(DatasetError, match=r"'data/action' lacks 1 chunk file\(s\) of its 36 committed steps"):
            ReplayStore.open(path, mode=mode)
    assert snapshot(path) == before  # the append changed nothing: no zeros written back
    rc, lines = cli(capsys, "dataset", "info", str(path))  # plain info: one line, exit 2
    assert rc == 2 and len(lines) == 1 and "dataset verify" in lines[0]
    rc, lines = cli(capsys, "dataset", "info", str(path), "--check")  # --check: the metadata, then every problem
    assert rc == 2 and any(ln.startswith("episodes") for ln in lines) and sum("is missing" in ln for ln in lines) == 2


def test_truncated_and_garbage_chunks(tmp_path, capsys):
    from fgo_studio.data.store import ReplayStore

    path = make(tmp_path)
    last_pc = path / "data" / "point_cloud_front" / "3.0.0"  # holds steps 30-35: the next append rewrites it
    last_pc.write_bytes(last_pc.read_bytes()[: len(last_pc.read_bytes()) // 2])
    (path / "data" / "sim_state" / "0.0").write_bytes(np.random.default_rng(0).bytes(200))
    lines = problems(capsys, path)
    assert len(lines) == 2, lines
    assert "'data/point_cloud_front' chunk 3.0.0 (steps 30-35, episode 2) cannot be decoded" in lines[0]
    assert "'data/sim_state' chunk 0.0 (steps 0-35, episodes 0-2) cannot be decoded" in lines[1]
    before = snapshot(path)
    with ReplayStore.open(path, mode="a") as store:  # present chunks: it opens, but the append refuses
        with pytest.raises(DatasetError, match=r"cannot append .* holding steps 0-35 cannot be read .*nothing was changed"):
            store.append_episode(synthetic_episode(3, T))
        assert store.n_episodes == N_EP and "appending" not in store._attrs
    assert snapshot(path) == before  # no 'appending' record, no array grown


def test_nan_and_inf_in_actions_and_states(tmp_path, capsys):
    import zarr

    path = make(tmp_path)
    root = zarr.open_group(str(path), mode="r+")  # behind the store's back: its writer refuses NaN
    root["data"]["action"][5, 1] = np.nan
    root["data"]["sim_state"][30] = np.inf
    lines = problems(capsys, path)
    assert len(lines) == 2, lines
    assert "'data/action' holds NaN or inf in 1 steps (5-5, episode 0)" in lines[0]
    assert "'data/sim_state' holds NaN or inf in 1 steps (30-30, episode 2)" in lines[1]


def test_a_shortened_episode_end(tmp_path, capsys):
    import zarr

    from fgo_studio.data.store import ReplayStore

    path = make(tmp_path)
    zarr.open_group(str(path), mode="r+")["meta"]["episode_ends"][N_EP - 1] = 30  # 36 -> 30
    with ReplayStore.open(path) as store:
        assert store.n_steps == 30  # what train and log would silently use
    lines = problems(capsys, path)
    assert len(lines) == 4 and all("has 36 rows but the committed episodes end at step 30" in ln for ln in lines), lines


def test_a_read_only_dataset_reads_without_a_lock_and_refuses_appends_in_one_line(tmp_path, capsys):
    """We run as root, whom the kernel lets write anywhere (a read-only bind mount needs privileges
    the CI lacks), so the folder is made read-only with chmod a-w: the store honours a folder with no
    write bit for anyone (``store_writer.read_only``), and also an EROFS/EACCES on its lock file."""
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.data.store_writer import read_only

    path = make(tmp_path)
    os.remove(path / ".lock")
    os.chmod(path, 0o555)
    try:
        assert read_only(str(path))
        with ReplayStore.open(path, mode="r") as store:
            assert store.n_episodes == N_EP and store.read("action").shape == (N_EP * T, 3)
        assert not (path / ".lock").exists()
        rc, lines = cli(capsys, "dataset", "verify", str(path))
        assert rc == 0 and not (path / ".lock").exists()
        with pytest.raises(DatasetError, match="is read-only") as exc:
            ReplayStore.open(path, mode="a")
        assert "\n" not in str(exc.value) and not (path / ".lock").exists()
    finally:
        os.chmod(path, 0o755)


def test_new_datasets_checksum_every_chunk_and_dp3_still_reads_them(tmp_path, capsys):
    """A CRC-32 per chunk (numcodecs 'crc32' filter) finds a flipped byte; DP3's ReplayBuffer.copy_from_path
    (zarr.copy_store of meta/ and data/<key> into memory, then zarr decodes) still reads the store."""
    import json

    import zarr

    from _dp3_helpers import create_indices, sample_sequence
    from fgo_studio.data.store import ReplayStore

    path = make(tmp_path)
    for arr in ("data/action", "data/point_cloud_front", "meta/episode_ends"):
        assert json.loads((path / arr / ".zarray").read_text())["filters"] == [{"id": "crc32"}], arr
    mem = zarr.MemoryStore()  # as DP3's ReplayBuffer.copy_from_store reads a dataset folder (no recompression)
    src = zarr.DirectoryStore(str(path))
    root = zarr.group(store=mem)
    zarr.copy_store(src, mem, source_path="/meta", dest_path="/meta")
    root.create_group("data", overwrite=True)
    for key in ("action", "agent_pos"):
        zarr.copy_store(src, mem, source_path=f"/data/{key}", dest_path=f"/data/{key}")
    ends = root["meta"]["episode_ends"][:]
    with ReplayStore.open(path) as store:
        assert ends.tolist() == store.episode_ends.tolist()
        np.testing.assert_array_equal(root["data"]["action"][:], store.read("action"))
        idx = create_indices(ends, 8, pad_before=1, pad_after=3)
        np.testing.assert_array_equal(sample_sequence(root["data"]["action"][:], 8, *idx[5]), sample_sequence(store.read("action"), 8, *idx[5]))
    chunk = path / "data" / "point_cloud_front" / "1.0.0"
    b = bytearray(chunk.read_bytes())
    b[len(b) // 2] ^= 0x04  # one flipped bit in the compressed bytes
    chunk.write_bytes(bytes(b))
    lines = problems(capsys, path)
    assert len(lines) == 1 and "'data/point_cloud_front' chunk 1.0.0 (steps 10-19, episodes 0-1) cannot be decoded" in lines[0], lines
