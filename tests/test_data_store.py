"""ReplayStore: append/reopen/resume, DP3-compatible layout, validation errors, rendered keys."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import zarr

from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import DatasetError, FGOStudioError
from _data_helpers import ATTRS, synthetic_episode


def _make(path, lengths=(5, 7, 3)):
    with ReplayStore.create(path, ATTRS) as s:
        for i, T in enumerate(lengths):
            assert s.append_episode(synthetic_episode(i, T)) == i
    return path


def test_append_reopen_resume(tmp_path):
    p = _make(tmp_path / "d.zarr", (5, 7))
    r = ReplayStore.open(p)
    assert r.n_episodes == 2 and r.n_steps == 12
    assert r.episode_ends.tolist() == [5, 12]
    assert r.keys() == ["action", "agent_pos", "point_cloud_front", "sim_state"]
    assert r.attrs["task"] == "lift" and r.attrs["schema_version"] == 2 and r.attrs["noise"] == {"kind": "none"}
    with ReplayStore.open(p, mode="a") as w:
        w.append_episode(synthetic_episode(2, 4))
    r.refresh()
    assert r.episode_ends.tolist() == [5, 12, 16]
    ep = r.get_episode(2)
    np.testing.assert_array_equal(ep["action"], synthetic_episode(2, 4)["action"])
    np.testing.assert_array_equal(r.get_episode(1)["sim_state"], synthetic_episode(1, 7)["sim_state"])
    assert ep["sim_state"].dtype == np.float64 and ep["action"].dtype == np.float32


def test_opens_like_dp3_replay_buffer(tmp_path):
    p = _make(tmp_path / "d.zarr")
    root = zarr.open(str(p), "r")
    assert json.load(open(os.path.join(p, ".zgroup")))["zarr_format"] == 2
    ends = root["meta"]["episode_ends"][:]
    assert ends.dtype == np.int64 and ends.tolist() == [5, 12, 15]
    for key in root["data"]:
        assert root["data"][key].shape[0] == ends[-1]
    assert root["data"]["point_cloud_front"].chunks[0] <= 16
    np.testing.assert_array_equal(root["data"]["action"][5:12], synthetic_episode(1, 7)["action"])


def test_readers_ignore_torn_append_and_writer_repairs_it(tmp_path):
    p = _make(tmp_path / "d.zarr", (5, 7))
    # Simulate our writer's torn append: tail marked in progress, arrays grown and episode_ends
    # extended, commit never written.
    root = zarr.open(str(p), "r+")
    root.attrs["appending"] = {"n_episodes": 3, "n_steps": 20, "new_keys": ["half_written"]}
    for key in root["data"]:
        a = root["data"][key]
        a.resize((20, *a.shape[1:]))
        a[12:20] = 9
    root["meta"]["episode_ends"].resize((3,))
    root["meta"]["episode_ends"][2] = 20
    root["data"].zeros("half_written", shape=(20, 2))
    open(os.path.join(p, "data", "action", "0.0.deadbeef.partial"), "wb").write(b"junk")
    r = ReplayStore.open(p)
    assert r.n_episodes == 2 and r.n_steps == 12 and "half_written" not in r.keys()
    with ReplayStore.open(p, mode="a") as w:
        dp3 = zarr.open(str(p), "r")
        assert dp3["meta"]["episode_ends"][:].tolist() == [5, 12]
        assert {k: dp3["data"][k].shape[0] for k in dp3["data"]} == {k: 12 for k in w.keys()}
        assert not os.path.exists(os.path.join(p, "data", "action", "0.0.deadbeef.partial"))
        w.append_episode(synthetic_episode(2, 3))
    np.testing.assert_array_equal(ReplayStore.open(p).get_episode(2)["action"], synthetic_episode(2, 3)["action"])


def test_one_writer_at_a_time(tmp_path):
    p = _make(tmp_path / "d.zarr", (3,))
    with ReplayStore.open(p, mode="a"):
        with pytest.raises(DatasetError, match="another process"):
            ReplayStore.open(p, mode="a")
        assert ReplayStore.open(p).n_episodes == 1  # readers are fine


def test_bad_episodes_are_refused_without_writing(tmp_path):
    p = _make(tmp_path / "d.zarr", (3,))
    with ReplayStore.open(p, mode="a") as w:
        ep = synthetic_episode(1, 4)
        with pytest.raises(DatasetError, match="missing required keys"):
            w.append_episode({k: v for k, v in ep.items() if k != "sim_state"})
        with pytest.raises(DatasetError, match="same length"):
            w.append_episode({**ep, "sim_state": ep["sim_state"][:2]})
        with pytest.raises(DatasetError, match="do not match"):
            w.append_episode({**ep, "extra": ep["action"]})
        with pytest.raises(DatasetError, match="per-step shape"):
            w.append_episode({**ep, "point_cloud_front": np.zeros((4, 9, 3), np.float32)})
        bad = ep["action"].copy()
        bad[1, 1] = np.nan
        with pytest.raises(DatasetError, match="NaN"):
            w.append_episode({**ep, "action": bad})
        with pytest.raises(DatasetError, match="dtype"):
            w.append_episode({**ep, "action": ep["action"].astype(np.complex64)})
    r = ReplayStore.open(p)
    assert r.n_episodes == 1 and zarr.open(str(p), "r")["data"]["action"].shape[0] == 3


def test_create_errors(tmp_path):
    with pytest.raises(DatasetError, match="'task'"):
        ReplayStore.create(tmp_path / "a.zarr", {k: v for k, v in ATTRS.items() if k != "task"})
    with pytest.raises(DatasetError, match="source"):
        ReplayStore.create(tmp_path / "a.zarr", {**ATTRS, "source": "magic"})
    assert not os.path.exists(tmp_path / "a.zarr")
    _make(tmp_path / "b.zarr", (2,))
    with pytest.raises(DatasetError, match="already exists"):
        ReplayStore.create(tmp_path / "b.zarr", ATTRS)
    with pytest.raises(DatasetError, match="read-only"):
        ReplayStore.open(tmp_path / "b.zarr").append_episode(synthetic_episode(0, 2))


# --- each corruption gets its own message -------------------------------------------------
def _corrupt_missing_key(p):
    shutil.rmtree(os.path.join(p, "data", "agent_pos"))


def _corrupt_short_key(p):
    zarr.open(str(p), "r+")["data"]["action"].resize((10, 3))


def _corrupt_dtype(p):
    root = zarr.open(str(p), "r+")
    a = root["data"]["action"][:]
    del root["data"]["action"]
    root["data"].array("action", a.astype(np.float64))


def _corrupt_ends_dtype(p):
    root = zarr.open(str(p), "r+")
    del root["meta"]["episode_ends"]
    root["meta"].array("episode_ends", np.array([5, 12, 15], np.int32))


def _corrupt_ends_order(p):
    zarr.open(str(p), "r+")["meta"]["episode_ends"][:] = np.array([5, 4, 15])


def _corrupt_schema(p):
    zarr.open(str(p), "r+").attrs["schema_version"] = 99


def _corrupt_no_schema(p):
    root = zarr.open(str(p), "r+")
    del root.attrs["schema_version"]


def _corrupt_no_meta(p):
    shutil.rmtree(os.path.join(p, "meta"))


def _corrupt_not_zarr(p):
    os.remove(os.path.join(p, ".zgroup"))


def _corrupt_ends_short(p):
    zarr.open(str(p), "r+")["meta"]["episode_ends"].resize((2,))


def _corrupt_zattrs(p):
    open(os.path.join(p, ".zattrs"), "w").write("{not json")


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (_corrupt_missing_key, "missing key 'data/agent_pos'"),
        (_corrupt_short_key, "'data/action' has 10 steps but meta/episode_ends says 15"),
        (_corrupt_dtype, "'data/action' has dtype float64, expected float32"),
        (_corrupt_ends_dtype, "must be 1-D int64, found 1-D int32"),
        (_corrupt_ends_order, "strictly increasing"),
        (_corrupt_schema, "schema version 99"),
        (_corrupt_no_schema, "no 'schema_version'"),
        (_corrupt_no_meta, "missing 'meta/episode_ends'"),
        (_corrupt_not_zarr, "not a zarr group"),
        (_corrupt_ends_short, "has 2 entries but 3 episodes are committed"),
        (_corrupt_zattrs, "not a readable zarr group"),
    ],
)
def test_corruption_errors(tmp_path, corrupt, message):
    p = str(_make(tmp_path / "d.zarr"))
    corrupt(p)
    for mode in ("r", "a"):
        with pytest.raises(DatasetError) as e:
            ReplayStore.open(p, mode=mode)
        assert message in str(e.value)
        assert isinstance(e.value, FGOStudioError)


def test_missing_path(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        ReplayStore.open(tmp_path / "nope.zarr")


def test_derived_keys_render_resume_and_demotion(tmp_path):
    p = _make(tmp_path / "d.zarr", (5, 7, 3))
    with ReplayStore.open(p, mode="a") as w:
        assert w.begin_derived_key("point_cloud_side", (4, 3)) == 0
        w.write_derived_episode("point_cloud_side", 0, np.full((5, 4, 3), 1.0))
        with pytest.raises(DatasetError, match="next to write"):
            w.write_derived_episode("point_cloud_side", 2, np.zeros((3, 4, 3)))
    r = ReplayStore.open(p)
    assert "point_cloud_side" not in r.keys() and r.partial_keys() == {"point_cloud_side": 1}
    with ReplayStore.open(p, mode="a") as w:
        assert w.begin_derived_key("point_cloud_side", (4, 3)) == 1  # resumes
        for i in (1, 2):
            w.write_derived_episode("point_cloud_side", i, np.full((w.episode_lengths[i], 4, 3), i + 1.0))
        assert "point_cloud_side" in w.keys()
        assert w.begin_derived_key("point_cloud_side", (4, 3)) == 3  # already complete
        np.testing.assert_array_equal(w.read("point_cloud_side")[:, 0, 0], [1] * 5 + [2] * 7 + [3] * 3)
        # A recorder appends without rendering: the rendered key becomes partial again.
        ep = synthetic_episode(3, 2)
        w.append_episode(ep)
        assert w.partial_keys() == {"point_cloud_side": 3} and "point_cloud_side" not in w.keys()
        # Re-render with another point count restarts the key.
        assert w.begin_derived_key("point_cloud_side", (6, 3)) == 0
    root = zarr.open(str(p), "r")
    assert root["data"]["point_cloud_side"].shape == (17, 6, 3)


def test_damaged_chunk_gives_dataset_error(tmp_path):
    p = _make(tmp_path / "d.zarr", (5,))
    open(os.path.join(p, "data", "sim_state", "0.0"), "wb").write(b"\x00garbage")
    with pytest.raises(DatasetError, match="cannot read steps 0:5 of 'data/sim_state'"):
        ReplayStore.open(p).get_episode(0)


def test_reader_beside_a_live_writer_sees_only_commits(tmp_path):
    p = _make(tmp_path / "d.zarr", (5,))
    reader = ReplayStore.open(p)
    with ReplayStore.open(p, mode="a") as w:
        w.append_episode(synthetic_episode(1, 6))
        assert reader.n_episodes == 1 and reader.n_steps == 5  # its snapshot until refresh
        np.testing.assert_array_equal(reader.get_episode(0)["action"], synthetic_episode(0, 5)["action"])
        reader.refresh()
        assert reader.episode_ends.tolist() == [5, 11]
        np.testing.assert_array_equal(reader.get_episode(1)["sim_state"], synthetic_episode(1, 6)["sim_state"])


def test_drop_last_episode_is_atomic_and_a_torn_drop_is_repaired(tmp_path):
    p = _make(tmp_path / "d.zarr", (5, 7, 3))
    with ReplayStore.open(p, mode="a") as w:
        assert w.drop_last_episode(attrs_update={"note": "dropped"}) == 2
        assert w.n_episodes == 2 and w.n_steps == 12 and w.attrs["note"] == "dropped"
    dp3 = zarr.open(str(p), "r")
    assert dp3["meta"]["episode_ends"][:].tolist() == [5, 12]
    assert {dp3["data"][k].shape[0] for k in dp3["data"]} == {12}
    # a SIGKILL right after the commit point (the arrays still hold the dropped rows): readers see
    # two episodes, the writer's open truncates the marked tail, and appending works again
    root = zarr.open(str(p), "r+")
    with ReplayStore.open(p, mode="a") as w:
        w._commit(n_episodes=1, appending={"n_episodes": 1, "n_steps": 5, "new_keys": []})
    assert ReplayStore.open(p).n_episodes == 1 and root["data"]["action"].shape[0] == 12
    with ReplayStore.open(p, mode="a") as w:
        assert root["data"]["action"].shape[0] == 5 and root["meta"]["episode_ends"][:].tolist() == [5]
        w.append_episode(synthetic_episode(9, 4))
    r = ReplayStore.open(p)
    assert r.episode_ends.tolist() == [5, 9]
    np.testing.assert_array_equal(r.get_episode(1)["action"], synthetic_episode(9, 4)["action"])
    with ReplayStore.open(p, mode="a") as w:
        w.drop_last_episode()
        w.drop_last_episode()
        assert w.n_episodes == 0
        with pytest.raises(DatasetError, match="no episode to drop"):
            w.drop_last_episode()
        w.append_episode(synthetic_episode(3, 2))
    assert ReplayStore.open(p).episode_ends.tolist() == [2]
    with pytest.raises(DatasetError, match="read-only"):
        ReplayStore.open(p).drop_last_episode()
