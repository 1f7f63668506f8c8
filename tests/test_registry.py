"""The method and task registries: an example method registered with one line shows up in the
config, the ``train`` CLI (its choices and a real training run), checkpoints, evaluation's
capability checks, ``log trace --ckpt`` and the Train form, with no other edit; tasks come from
one table."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fgo_studio import registry
from fgo_studio.config import PolicyConfig, make_policy_config
from fgo_studio.errors import ConfigError
from tests._example_method import EXAMPLE, MLPHead, MLPHeadPolicy

SHAPES = {"agent_pos": (16,), "object_state": (10,)}


@pytest.fixture
def example():
    registry.register_method(EXAMPLE)
    try:
        yield EXAMPLE.name
    finally:
        registry.unregister_method(EXAMPLE.name)


def test_registry_is_torch_free_and_lists_the_builtin_methods():
    code = ("import sys; from fgo_studio import registry; import trainers.train.config; "
            "from fgo_studio.methods import default_settings; "
            "[default_settings(m) for m in registry.method_names()]; "
            "print(registry.method_names()[:2], 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "('dp3', 'fgo') False"  # the built-ins first; every method's settings load torch-free
    assert registry.get_method("fgo").uses_cutoff and not registry.get_method("dp3").uses_cutoff
    assert "fgo" in registry.methods_with(uses_cutoff=True) and "dp3" not in registry.methods_with(uses_cutoff=True)
    assert registry.method_label("fgo") == "FGO" and registry.method_label("old_name") == "OLD_NAME"


def test_unknown_or_malformed_methods_are_refused_with_the_registered_names():
    with pytest.raises(ConfigError, match=r"unknown method 'nope'; registered: dp3, fgo"):
        make_policy_config("nope", SHAPES, 10)
    with pytest.raises(ConfigError, match="target must be 'package.module:ClassName'"):
        registry.MethodInfo("x", "no_colon", "X", (0, 0, 0))
    with pytest.raises(ConfigError, match="already registered"):
        registry.register_method(registry.MethodInfo("fgo", "a.b:C", "other", (1, 2, 3)))
    assert registry.get_method("fgo").label == "FGO"


def test_example_method_trains_through_the_cli_and_its_checkpoint_loads(example, tmp_path, capsys):
    import torch

    from fgo_studio.checkpoint import load_checkpoint
    from fgo_studio.cli import main
    from trainers.evaluate.runner import apply_sampling_overrides
    from trainers.synthetic import make_synthetic_store

    cfg = make_policy_config(example, SHAPES, 10)
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    data = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=3, T=24, seed=0)
    out = tmp_path / "run"
    rc = main(["train", "--policy", example, "--dataset", str(data), "--out", str(out), "--steps", "3", "--batch-size", "4",
               "--num-inference-steps", "2", "--val-every", "0", "--ckpt-every", "3", "--device", "cpu", "--threads", "1",
               "--settings", "width=24"])
    assert rc == 0
    ck = load_checkpoint(out / "checkpoints" / "latest.pt")
    assert ck.config.policy == example and isinstance(ck.policy, MLPHeadPolicy) and isinstance(ck.policy.unet, MLPHead)
    # its own settings reached the network through the CLI and came back from the checkpoint
    assert ck.config.settings.width == 24 and ck.policy.unet.net[0].out_features == 24
    obs = {k: torch.zeros((1, 2, *s)) for k, s in ck.config.obs_shape_dict.items()}
    act = ck.policy.eval().predict_action(obs, generator=torch.Generator().manual_seed(0)).action
    assert act.shape == (1, 8, 10) and torch.isfinite(act).all()
    with pytest.raises(ConfigError, match="apply to methods with a cut-off"):  # a capability check, not a name check
        apply_sampling_overrides([ck], {"f_base": 4})

    # log trace: the example beside untrained DP3 and FGO, all from one x_T, read back from the .rrd
    from tests._inspect_helpers import read_rrd

    rrd_path = tmp_path / "trace.rrd"
    ckpt = str(out / "checkpoints" / "latest.pt")
    assert main(["log", "trace", "--ckpt", f"{example}={ckpt}", "--ckpt", "dp3=untrained", "--ckpt", "fgo=untrained",
                 "--dataset", str(data), "--frame", "3", "--out", str(rrd_path)]) == 0
    rrd = read_rrd(rrd_path)
    assert {f"/world/{example}/x0_hat", f"/world/{example}/final", "/world/dp3/final", "/world/fgo/final",
            "/trace/compare/x0_hat_distance", "/trace/compare/fgo/x0_hat_distance"} <= set(rrd)
    capsys.readouterr()
    assert main(["log", "trace", "--ckpt", ckpt, "--dataset", str(data), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "--ckpt takes NAME=PATH" in capsys.readouterr().err


def test_example_method_is_a_choice_of_train_help(example, capsys):
    from fgo_studio.cli import main

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    assert "mlp_head" in capsys.readouterr().out


def test_example_method_is_in_the_train_form(example, tmp_path):
    from viewers.studio.app import StudioApp
    from viewers.panels.train import TrainPanel

    app = StudioApp(host="127.0.0.1", port=0, verbose=False, workspace=tmp_path / "ws", panels=[TrainPanel])
    try:
        assert tuple(app.ctx.panel(TrainPanel).f_policy.options) == registry.method_names()
        assert tuple(app.ctx.panel(TrainPanel).f_policy.options)[-1] == "mlp_head"
    finally:
        app.close()


def test_tasks_come_from_one_table():
    from fgo_studio.sim.experts import expert_class, expert_tasks
    from fgo_studio.sim.experts.square import SquareExpert
    from fgo_studio.sim.tasks import TASKS, get_task, task_names

    assert task_names() == tuple(TASKS) == ("lift", "stack", "can", "square", "stack_three", "three_piece_assembly",
                                            "adroit_hammer", "adroit_door", "adroit_pen")
    assert expert_tasks() == task_names() and expert_class("square") is SquareExpert
    assert {n: get_task(n).demos for n in task_names()} == {"lift": 20, "stack": 40, "can": 50, "square": 40,
                                                            "stack_three": 50, "three_piece_assembly": 50,
                                                            "adroit_hammer": 10, "adroit_door": 10, "adroit_pen": 10}  # paper
    with pytest.raises(ConfigError, match="unknown task 'nope'"):
        get_task("nope")


def test_example_method_is_an_experiment_method_and_smoothers_wrap_any_method(example):
    import tyro

    from trainers.experiments.smoothness import SmoothnessArgs, _method_evals, train_runs

    args = tyro.cli(SmoothnessArgs, args=["--methods", "dp3", example, "fgo", "--smoothed", example, "--lowpass", "4",
                                          "--ablations", "cosine", "no_kfc"])
    table = [(key, label, baseline, run) for key, label, baseline, run, _ in _method_evals(args)]
    assert table == [
        ("dp3", "DP3", "none", "dp3"),
        (example, "MLP head", "none", example),
        (f"{example}_lowpass4", "MLP head + low-pass (f=4)", "lowpass4", example),
        (f"{example}_ensemble", "MLP head + temporal ensemble", "ensemble", example),
        ("fgo", "FGO", "none", "fgo"),
        ("fgo_cosine", "FGO, cosine schedule", "none", "fgo"),
        ("fgo_no_kfc", "FGO, no KFC (β = 0)", "none", "fgo_no_kfc"),
    ]
    assert train_runs(args) == {"dp3": ("dp3", {}), example: (example, {}), "fgo": ("fgo", {}),
                                "fgo_no_kfc": ("fgo", {"kfc_beta": 0.0})}
    with pytest.raises(ConfigError, match="--smoothed methods must be among --methods"):
        SmoothnessArgs(methods=("fgo",), smoothed=("dp3",))
    with pytest.raises(ConfigError, match="--ablations need a method with a cut-off"):
        SmoothnessArgs(methods=("dp3", example), smoothed=(), ablations=("cosine",))
