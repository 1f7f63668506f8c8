"""fgo_studio.atomic: content written, no temporary file left, old file kept on failure, fsync called."""

from __future__ import annotations

import json
import os
import stat

import pytest

from fgo_studio import atomic
from fgo_studio.atomic import atomic_path, atomic_write_bytes, atomic_write_json, atomic_write_text


def _names(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def fsyncs(monkeypatch):
    """Count ``os.fsync`` calls (the real fsync still runs)."""
    calls: list[int] = []
    real = os.fsync

    def counting(fd):
        calls.append(fd)
        return real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    return calls


def test_bytes_text_json_write_content_and_leave_no_temp(tmp_path):
    p = atomic_write_bytes(tmp_path / "a.bin", b"\x00\x01abc")
    assert p == tmp_path / "a.bin" and p.read_bytes() == b"\x00\x01abc"
    atomic_write_text(tmp_path / "b.md", "± ³ −\nline\n")
    assert (tmp_path / "b.md").read_bytes() == "± ³ −\nline\n".encode()
    atomic_write_json(tmp_path / "c.json", {"b": 1, "a": [1, 2]}, indent=2, sort_keys=True)
    assert (tmp_path / "c.json").read_text() == json.dumps({"a": [1, 2], "b": 1}, indent=2, sort_keys=True)
    atomic_write_bytes(tmp_path / "a.bin", b"new")  # over an existing file
    assert (tmp_path / "a.bin").read_bytes() == b"new"
    assert _names(tmp_path) == ["a.bin", "b.md", "c.json"]


def test_creates_the_folder_and_gives_ordinary_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "x" / "y" / "f.txt", "hi")
    finally:
        os.umask(umask)
    assert p.read_text() == "hi"
    assert stat.S_IMODE(p.stat().st_mode) == 0o644  # not mkstemp's 0600


def test_fsync_is_called_for_file_and_folder(tmp_path, fsyncs):
    atomic_write_bytes(tmp_path / "a.bin", b"x")
    assert len(fsyncs) == 2  # the temporary file, then the folder
    fsyncs.clear()
    with atomic_path(tmp_path / "b.bin") as tmp:
        tmp.write_bytes(b"y")
    assert len(fsyncs) == 2 and (tmp_path / "b.bin").read_bytes() == b"y"


def test_the_file_is_fsynced_before_the_rename(tmp_path, monkeypatch):
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b))[1])
    atomic_write_json(tmp_path / "a.json", [1])
    assert events == ["fsync", "replace", "fsync"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temp(tmp_path, monkeypatch):
    target = tmp_path / "a.json"
    atomic_write_json(target, {"v": 1})

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_json(target, {"v": 2})
    assert json.loads(target.read_text()) == {"v": 1} and _names(tmp_path) == ["a.json"]


def test_an_unencodable_object_raises_before_touching_the_folder(tmp_path):
    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "a.json", {"x": object()})
    assert _names(tmp_path) == []


def test_atomic_path_body_raising_mid_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "fig.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as tmp:
            assert tmp.parent == tmp_path and tmp.name.startswith(".fig.png.") and tmp.name.endswith(".tmp")
            with open(tmp, "wb") as f:
                f.write(b"partial")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old" and _names(tmp_path) == ["fig.png"]


def test_atomic_path_keyboard_interrupt_also_cleans_up(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(tmp_path / "a", suffix=".partial") as tmp:
            assert tmp.name.endswith(".partial")
            tmp.write_bytes(b"x")
            raise KeyboardInterrupt
    assert _names(tmp_path) == []


def test_atomic_path_writes_by_name_and_replaces(tmp_path):
    np = pytest.importorskip("numpy")
    target = tmp_path / "a.npz"
    target.write_bytes(b"old")
    with atomic_path(target) as tmp, open(tmp, "wb") as f:
        np.savez(f, x=np.arange(3))
    with np.load(target) as z:
        assert z["x"].tolist() == [0, 1, 2]
    assert _names(tmp_path) == ["a.npz"]


def test_atomic_path_hard_link_onto_the_same_file_leaves_no_temp(tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.write_bytes(b"abc")
    for _ in range(2):  # the second time ``dst`` already is ``src``: rename(2) would keep the temp name
        with atomic_path(dst, suffix=".link") as tmp:
            os.remove(tmp)
            os.link(src, tmp)
    assert _names(tmp_path) == ["dst", "src"] and os.path.samefile(src, dst)


def test_atomic_path_body_that_removes_the_file_fails(tmp_path):
    with pytest.raises(FileNotFoundError):
        with atomic_path(tmp_path / "a") as tmp:
            os.remove(tmp)
    assert _names(tmp_path) == []


def test_folder_fsync_is_best_effort(tmp_path, monkeypatch):
    real = os.fsync

    def fsync(fd):
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise OSError("EINVAL: no fsync on this folder")
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    atomic_write_bytes(tmp_path / "a", b"x")
    assert (tmp_path / "a").read_bytes() == b"x"
    atomic.fsync_dir(tmp_path / "missing")  # no error either
