"""`fgo-studio grid` without running cells: method specs from the registry, protocols, the plan,
grid.json, and the tables computed from cell files (through `fgo-studio results`)."""

import json
import subprocess
import sys

import pytest

from fgo_studio.errors import ConfigError
from trainers.experiments.cell import CELL_KIND, parse_method_spec
from trainers.experiments.grid import GridArgs, plan_groups, write_grid_file
from trainers.experiments.protocols import PROTOCOLS, Protocol, eval_steps, get_protocol


def test_method_specs_come_from_the_registry():
    from fgo_studio.registry import MethodInfo, register_method, unregister_method

    s = parse_method_spec("dp3+lowpass4")
    assert (s.method, s.baseline, s.name, s.label) == ("dp3", "lowpass4", "dp3+lowpass4", "DP3 + low-pass (f=4)")
    assert parse_method_spec("fgo").label == "FGO" and parse_method_spec("dp3+ensemble").label == "DP3 + temporal ensemble"
    with pytest.raises(ConfigError, match="unknown method 'nope'"):
        parse_method_spec("nope")
    # a bare smoother wraps the registry's baseline, as the issue's `--methods dp3 fgo lowpass4` writes it
    assert parse_method_spec("lowpass4").name == "dp3+lowpass4" and parse_method_spec("ensemble").name == "dp3+ensemble"
    assert GridArgs(methods=("dp3", "fgo", "lowpass4")).methods == ("dp3", "fgo", "dp3+lowpass4")
    with pytest.raises(ConfigError, match="each once"):
        GridArgs(methods=("dp3+lowpass4", "lowpass4"))
    with pytest.raises(ConfigError, match="unknown baseline 'lowpassx'"):
        parse_method_spec("lowpassx")
    with pytest.raises(ConfigError, match="unknown baseline 'blur'"):
        parse_method_spec("dp3+blur")
    with pytest.raises(ConfigError, match="METHOD\\+SMOOTHER"):
        parse_method_spec("dp3+")
    # any registered name is a grid method, with no change to the grid
    register_method(MethodInfo("grid_probe", "fgo_studio.policies.dp3:DP3Policy", "Probe", (1, 2, 3)))
    try:
        groups = plan_groups(GridArgs(protocol="smoke", tasks=("lift", "can"), methods=("grid_probe", "dp3", "grid_probe+lowpass8"),
                                      seeds=(1, 0)), "abc")
    finally:
        unregister_method("grid_probe")
    assert [(g["seed"], g["task"], g["method"], g["specs"]) for g in groups] == [
        (1, "lift", "grid_probe", ["grid_probe", "grid_probe+lowpass8"]), (1, "lift", "dp3", ["dp3"]),
        (1, "can", "grid_probe", ["grid_probe", "grid_probe+lowpass8"]), (1, "can", "dp3", ["dp3"]),
        (0, "lift", "grid_probe", ["grid_probe", "grid_probe+lowpass8"]), (0, "lift", "dp3", ["dp3"]),
        (0, "can", "grid_probe", ["grid_probe", "grid_probe+lowpass8"]), (0, "can", "dp3", ["dp3"])]
    assert groups[0]["protocol"]["name"] == "smoke" and groups[0]["code"] == "abc"


def test_protocols():
    from fgo_studio.sim.tasks import TASKS

    paper, cpu = get_protocol("paper"), get_protocol("cpu")
    assert [paper.demos_for(t) for t in ("lift", "can", "square", "stack")] == [20, 50, 40, 40]  # the paper's table of tasks
    assert all(cpu.demos_for(t) == spec.demos for t, spec in TASKS.items()) and get_protocol("smoke").demos_for("square") == 2
    assert (paper.epochs, paper.batch_size, paper.evals, paper.episodes, paper.select) == (3000, 512, 5, 50, "best")
    from fgo_studio.sim.rollout import PAPER_SUCCESS_HOLD

    assert paper.success_hold == cpu.success_hold == PAPER_SUCCESS_HOLD == 11 and get_protocol("smoke").success_hold == 1
    assert paper.train_steps(7) == 21000 and cpu.train_steps(7) == 6000
    assert eval_steps(21000, 5) == [4200, 8400, 12600, 16800, 21000] and eval_steps(40, 2) == [20, 40]
    assert eval_steps(6001, 3) == [2000, 4000, 6001] and eval_steps(2, 5) == [1, 2]
    with pytest.raises(ConfigError, match="exactly one of epochs and steps"):
        Protocol("x", "", steps=10, epochs=3)
    with pytest.raises(ConfigError, match="unknown protocol 'nope'; expected one of paper, cpu, cpu-last, smoke"):
        get_protocol("nope")
    assert set(PROTOCOLS) == {"paper", "cpu", "cpu-last", "smoke"}
    # cpu-last: the README's point-cloud Can table (6000 steps, --drop-static, the last checkpoint, first-step success)
    last = get_protocol("cpu-last")
    assert (last.steps, last.evals, last.select, last.success_hold, last.drop_static, last.obs) == (6000, 1, "last", 1, True, "pointcloud")
    assert not cpu.drop_static and eval_steps(last.steps, last.evals) == [6000]
    with pytest.raises(ConfigError, match="drop_static changes point clouds"):
        Protocol("x", "", obs="lowdim", steps=10, drop_static=True)
    from pathlib import Path

    from trainers.experiments.cell import dataset_path

    assert dataset_path(Path("o"), "can", last, 0).name == "can_pointcloud_moving_human_50demos_seed0.zarr"
    assert dataset_path(Path("o"), "can", cpu, 0).name == "can_pointcloud_human_50demos_seed0.zarr"


def test_grid_args_and_grid_file(tmp_path):
    with pytest.raises(ConfigError, match="--seeds must name at least one seed, each once"):
        GridArgs(seeds=(0, 0))
    with pytest.raises(ConfigError, match="--address names a Ray cluster; it needs --backend ray"):
        GridArgs(address="1.2.3.4:6379")
    doc = write_grid_file(GridArgs(protocol="smoke", methods=("dp3",), seeds=(0,)), tmp_path, "v1")
    again = write_grid_file(GridArgs(protocol="smoke", methods=("fgo",), seeds=(1,)), tmp_path, "v2")
    assert doc["methods"] == ["dp3"] and again["methods"] == ["dp3", "fgo"] and again["seeds"] == [0, 1]
    assert again["code"] == "v1"  # the code the grid was started with
    with pytest.raises(ConfigError, match="a grid folder holds one protocol"):
        write_grid_file(GridArgs(protocol="cpu"), tmp_path, "v3")


def _cell(task, method, label, seed, success, jerk, steps=(20, 40)):
    agg = {"success_rate": {"mean": success, "std": 0.5, "n": 2}, "jerk_rms": {"mean": jerk, "std": 1.0, "n": 2},
           "atv": {"mean": 0.01 * jerk, "std": 0.0, "n": 2}, "latency_ms": {"mean": 12.5, "std": 1.0, "n": 2},
           "length": {"mean": 10.0, "std": 0.0, "n": 2}}
    return {"kind": CELL_KIND, "task": task, "method": method, "label": label, "seed": seed, "protocol": "smoke",
            "selected_step": steps[-1], "aggregate": agg, "train_steps": steps[-1], "val_loss": [[steps[-1], 0.25]],
            "evals": [{"step": s, "aggregate": agg} for s in steps], "wall_s": {"train": 120.0 * (seed + 1), "eval": 60.0}}


def test_tables_are_computed_from_the_cell_files(tmp_path):
    root = tmp_path / "results"
    g = root / "tiny-grid"
    cells = [_cell("lift", "dp3", "DP3", 0, 0.5, 10.0), _cell("lift", "dp3", "DP3", 1, 1.0, 20.0),
             _cell("square", "dp3", "DP3", 0, 0.25, 30.0), _cell("lift", "dp3+lowpass4", "DP3 + low-pass (f=4)", 0, 0.0, 5.0)]
    for c in cells:
        p = g / "cells" / c["task"] / c["method"] / f"seed_{c['seed']}" / "results.json"
        p.parent.mkdir(parents=True)
        p.write_text(json.dumps(c))
    (g / "grid.json").write_text(json.dumps({"kind": "fgo-studio grid", "protocol": "smoke", "tasks": ["lift", "square"],
                                             "methods": ["dp3", "dp3+lowpass4"], "seeds": [0, 1],
                                             "protocol_settings": get_protocol("smoke").to_dict(), "code": "abc1234"}))
    (g / "meta.json").write_text(json.dumps({"title": "A tiny grid", "machine": "2-core CPU"}))
    out = tmp_path / "docs"
    gen = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "results", "--root", str(root), "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    page = (out / "tiny-grid.md").read_text()
    assert page.startswith("<!-- generated by `fgo-studio results`") and "# A tiny grid" in page
    # lift: seeds 50 % and 100 % -> 75.0 ± 35.4 (sample std); square: one seed; average over the two tasks
    assert "| DP3 | 75.0 ± 35.4 (n=2) | 25.0 ± 0.0 (n=1) | 50.0 |" in page
    assert "| DP3 + low-pass (f=4) | 0.0 ± 0.0 (n=1) | — | n/a |" in page
    assert "| DP3 | 88.7 ± 4.2 | 36.7 ± 1.2 | 62.7 |" in page  # the paper's figures beside ours
    assert "| DP3 | 0.1500 ± 0.0707 / 15.00 ± 7.07 | 0.3000 ± 0.0000 / 30.00 ± 0.00 |" in page
    assert "| lift | DP3 | 40 | 3.0 ± 1.4 | 12.5 ± 0.0 | 1.0 ± 0.0 | s0: 40 / 50.0; s1: 40 / 100.0 |" in page
    assert "| DP3 | 75.0 | 75.0 | 0.2500 |" in page  # success against step (both evaluations) and the last val loss
    assert "| [A tiny grid](tiny-grid.md) | smoke | lift, square | 4 | DP3 50.0, DP3 + low-pass (f=4) n/a |" in (out / "index.md").read_text()
    check = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "results", "--root", str(root), "--out", str(out), "--check"],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr  # byte-identical when regenerated

    bad = g / "cells" / "lift" / "dp3" / "seed_1" / "results.json"
    bad.write_text(json.dumps({**cells[1], "seed": "one"}))
    gen = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "results", "--root", str(root), "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert gen.returncode == 2 and "seed_1/results.json: expected 'seed' to be int, found str" in gen.stderr


def test_the_grid_command_does_not_import_ray():
    code = ("import sys; import trainers.experiments.grid, trainers.experiments.cell, trainers.experiments.grid_tables; "
            "from trainers.experiments.grid import GridArgs, plan_groups; plan_groups(GridArgs(protocol='smoke'), 'x'); "
            "assert 'ray' not in sys.modules")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120).returncode == 0
