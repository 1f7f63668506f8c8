"""``fgo-studio results``: docs/results/ from results/, deterministic, with --check and clear errors.

The synthetic results folders are written by the experiment's own writers (``run_smoothness`` and
``run_seeds``) with the dataset generation, the trainings, the rollouts and the figures replaced
by stubs; the evaluation aggregates come from ``trainers.evaluate.runner.aggregate``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import trainers.experiments.smoothness as experiment
from trainers.evaluate.runner import aggregate
from trainers.experiments.smoothness import SmoothnessArgs, run_seeds, run_smoothness
from trainers.experiments.results import GENERATED, main

REPO = Path(__file__).resolve().parents[1]
PROG = "fgo-studio results"

SUCCESS = {"dp3": 0.6, "dp3_lowpass4": 0.75, "dp3_ensemble": 0.5, "fgo": 0.8}
"""Success rate of each method in the stub evaluations (of 20 episodes: exact in binary steps of 0.05)."""
JERK = {"dp3": 90.0, "dp3_lowpass4": 40.0, "dp3_ensemble": 70.0, "fgo": 60.0}


@pytest.fixture
def stub_experiment(monkeypatch):
    """Replace generation, training, evaluation rollouts and plotting; everything else is the experiment's."""
    import fgo_studio.data.generate as generate
    import trainers.experiments.plots as plots

    monkeypatch.setattr(generate, "generate_dataset", lambda task, n, **kw: {"episodes": n, "task": task})
    for name in ("plot_tradeoff", "plot_val_loss", "plot_success_vs_step"):
        monkeypatch.setattr(plots, name, lambda *a, **k: None)
    monkeypatch.setattr(experiment, "_train_one", lambda cfg: str(Path(cfg.out) / "checkpoints" / "latest.pt"))

    def fake_eval(cfg):
        key = Path(cfg.out).stem
        seeds = list(range(cfg.seed, cfg.seed + cfg.episodes))
        k = round(SUCCESS[key] * cfg.episodes) - cfg.seed  # a different seed changes the numbers a little
        eps = [{"seed": s, "success": i < k, "length": 50 + i, "atv": 0.01 + 0.001 * i, "jerk_rms": JERK[key] + (i % 3) + cfg.seed,
                "latency_ms": 5.0, "n_plans": 10} for i, s in enumerate(seeds)]
        ck = cfg.checkpoints[0]
        return {"task": cfg.task, "obs_mode": "lowdim", "model_seed": 0, "baseline": cfg.baseline, "seeds": seeds,
                "sampling_overrides": cfg.sampling_overrides(), "episodes": cfg.episodes, "device": "cpu", "time": 1.0,
                "checkpoints": [{"checkpoint": ck, "policy": Path(ck).parent.parent.name, "step": 800, "uses_ema": True,
                                 "aggregate": aggregate(eps), "episodes": eps}]}

    monkeypatch.setattr(experiment, "_eval_one", fake_eval)


def _args(out: Path, **kw) -> SmoothnessArgs:
    return SmoothnessArgs(out=str(out), task="lift", obs="lowdim", demos=10, train_steps=800, batch_size=32, episodes=20,
                          lowpass=(4,), parallel=1, threads=1, device="cpu", **kw)


@pytest.fixture
def results_root(tmp_path, stub_experiment) -> Path:
    """``results/`` with a one-seed run (with meta.json) and a --seeds run (with its per-seed files)."""
    root = tmp_path / "results"
    one = root / "b-one-seed"
    run_smoothness(_args(tmp_path / "exp1", curve=True))  # no periodic checkpoints: the curve has the last step only
    one.mkdir(parents=True)
    shutil.copy(tmp_path / "exp1" / "results.json", one / "results.json")
    (one / "meta.json").write_text(json.dumps({"title": "Lift smoke", "command": "fgo-studio experiment smoothness --demos 10",
                                               "code": "abc1234", "machine": "2-core CPU, shared", "notes": "Smoke size."}))
    many = root / "a-three-seeds"
    run_seeds(_args(tmp_path / "exp3", seeds=(0, 1, 2)))
    many.mkdir(parents=True)
    shutil.copy(tmp_path / "exp3" / "results.json", many / "results.json")
    for s in (0, 1, 2):
        (many / f"seed_{s}").mkdir()
        shutil.copy(tmp_path / "exp3" / f"seed_{s}" / "results.json", many / f"seed_{s}" / "results.json")
    return root


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_tables_hold_the_numbers_of_the_results_files(results_root, tmp_path):
    out = tmp_path / "docs"
    assert main(["--root", str(results_root), "--out", str(out)], PROG) == 0
    assert sorted(p.name for p in out.iterdir()) == ["a-three-seeds.md", "b-one-seed.md", "index.md"]

    one = (out / "b-one-seed.md").read_text()
    assert one.startswith(GENERATED + "\n\n# Lift smoke\n")
    assert "fgo-studio experiment smoothness --demos 10" in one and "`abc1234`" in one and "2-core CPU, shared" in one
    assert "evaluation episodes on seeds 0..19 (the same for every method)" in one and "## Notes\n\nSmoke size." in one
    # success 0.6 over 20 episodes: 60.0 ± 49.0 (population std); JerkRMS and ATV from the same aggregates
    agg = json.loads((results_root / "b-one-seed" / "results.json").read_text())["evaluations"]["dp3"]["checkpoints"][0]["aggregate"]
    dp3 = f"| DP3 | 60.0 ± 49.0 (n=20) | {agg['jerk_rms']['mean']:.2f} ± {agg['jerk_rms']['std']:.2f} | " \
          f"{agg['atv']['mean']:.4f} ± {agg['atv']['std']:.4f} |"
    assert dp3 in one
    assert "| DP3 + low-pass (f=4) | 75.0 ± 43.3 (n=20) |" in one and "| FGO | 80.0 ± 40.0 (n=20) |" in one
    assert "| training step | DP3: success (%) / JerkRMS | FGO: success (%) / JerkRMS |\n|---|---|---|\n| 800 | 60.0 / 90.95 | 80.0 / 60.95 |" in one
    rows = [ln.split(" | ")[0] for ln in one.splitlines() if ln.startswith("| ") and "(n=" in ln]
    assert rows == ["| DP3", "| DP3 + low-pass (f=4)", "| DP3 + temporal ensemble", "| FGO"]  # the experiment's order

    many = (out / "a-three-seeds.md").read_text()
    assert "# a-three-seeds\n" in many and "Command: not recorded" in many  # no meta.json
    assert "Training seeds: 0, 1, 2" in many
    # seed s has 12 - s successes of 20 for DP3: 60, 55, 50 → 55.0 ± 5.0 over seeds (sample std), n = 3 seeds
    assert "| DP3 | 55.0 ± 5.0 (n=3) |" in many and "| 60 / " in many.split("| DP3 |")[1].splitlines()[0]
    assert "n/a" not in many.split("| DP3 |")[1].splitlines()[0]  # ATV from the per-seed files

    index = (out / "index.md").read_text()
    lines = [ln for ln in index.splitlines() if ln.startswith("| [")]
    assert [ln.split("](")[1].split(")")[0] for ln in lines] == ["a-three-seeds.md", "b-one-seed.md"]  # sorted by name
    assert lines[1] == ("| [Lift smoke](b-one-seed.md) | lift, lowdim, 10 demos, 800 steps, 20 episodes | 0 | FGO vs DP3 | "
                        "80.0 ± 40.0 vs 60.0 ± 49.0 | 60.95 ± 0.80 vs 90.95 ± 0.80 | −33.0 | `abc1234` |")
    assert lines[0].startswith("| [a-three-seeds](a-three-seeds.md) | lift, lowdim, 10 demos, 800 steps, 20 episodes | 0, 1, 2 | "
                               "FGO vs DP3 | 75.0 ± 5.0 vs 55.0 ± 5.0 |")
    assert "JerkRMS against DP3: FGO −33.0 %." in one  # (60.95 - 90.95) / 90.95


def test_a_results_file_from_before_methods_reads_as_dp3_and_fgo(results_root, tmp_path):
    """Results files written before --methods / --smoothed existed (no such args) give the same tables."""
    out_new, out_old = tmp_path / "new", tmp_path / "old"
    assert main(["--root", str(results_root), "--out", str(out_new)], PROG) == 0
    for f in results_root.rglob("results.json"):
        d = json.loads(f.read_text())
        assert d["args"]["methods"] == ["dp3", "fgo"] and d["args"]["smoothed"] == ["dp3"]
        del d["args"]["methods"], d["args"]["smoothed"]
        f.write_text(json.dumps(d))
    assert main(["--root", str(results_root), "--out", str(out_old)], PROG) == 0
    assert _files(out_old) == _files(out_new)


def test_output_is_byte_identical_and_check_finds_edits(results_root, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["--root", str(results_root), "--out", str(a)], PROG) == 0
    assert main(["--root", str(results_root), "--out", str(b)], PROG) == 0
    assert _files(a) == _files(b)
    first = _files(a)
    assert main(["--root", str(results_root), "--out", str(a)], PROG) == 0  # again into the same folder
    assert _files(a) == first

    (a / "README.md").write_text("# hand-written, kept\n")
    assert main(["--root", str(results_root), "--out", str(a), "--check"], PROG) == 0  # README.md is not generated
    (a / "b-one-seed.md").write_text(first["b-one-seed.md"].decode().replace("60.0", "61.0"))
    (a / "index.md").unlink()
    capsys.readouterr()
    assert main(["--root", str(results_root), "--out", str(a), "--check"], PROG) == 1
    err = capsys.readouterr().err
    assert "b-one-seed.md" in err and "index.md" in err and "a-three-seeds.md" not in err
    assert main(["--root", str(results_root), "--out", str(a)], PROG) == 0
    assert main(["--root", str(results_root), "--out", str(a), "--check"], PROG) == 0
    assert (a / "README.md").read_text() == "# hand-written, kept\n"

    # a run removed from results/: its generated table is stale (reported, then removed)
    shutil.rmtree(results_root / "a-three-seeds")
    assert main(["--root", str(results_root), "--out", str(a), "--check"], PROG) == 1
    assert "a-three-seeds.md" in capsys.readouterr().err
    assert main(["--root", str(results_root), "--out", str(a)], PROG) == 0
    assert sorted(p.name for p in a.iterdir()) == ["README.md", "b-one-seed.md", "index.md"]


@pytest.mark.parametrize("damage, expected", [
    (lambda p: p.write_text('{"args": {'), "not valid JSON"),
    (lambda p: p.write_text(json.dumps({k: v for k, v in json.loads(p.read_text()).items() if k != "rows"})),
     "expected 'rows' to be a list of table rows; it is missing"),
    (lambda p: p.write_text(json.dumps(_set_success(json.loads(p.read_text()), "0.6"))),
     "to be a number; found the string '0.6'"),
    (lambda p: p.write_text("[]"), "expected the file to be a JSON object"),
])
def test_bad_results_file_exits_2_naming_it(results_root, tmp_path, capsys, damage, expected):
    from fgo_studio.cli import main as cli

    bad = results_root / "b-one-seed" / "results.json"
    damage(bad)
    rc = cli(["results", "--root", str(results_root), "--out", str(tmp_path / "docs")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith(f"{PROG}: error: {bad.as_posix()}: ") and expected in err, err
    assert not (tmp_path / "docs").exists()  # nothing written


def _set_success(d: dict, value) -> dict:
    d["evaluations"]["fgo"]["checkpoints"][0]["aggregate"]["success_rate"]["mean"] = value
    return d


def test_bad_meta_and_missing_results_exit_2(results_root, tmp_path, capsys):
    from fgo_studio.cli import main as cli

    (results_root / "b-one-seed" / "meta.json").write_text(json.dumps({"titel": "typo"}))
    assert cli(["results", "--root", str(results_root), "--out", str(tmp_path / "d")]) == 2
    assert "b-one-seed/meta.json: unknown fields ['titel']" in capsys.readouterr().err
    (results_root / "b-one-seed" / "meta.json").unlink()
    (results_root / "c-empty").mkdir()
    assert cli(["results", "--root", str(results_root), "--out", str(tmp_path / "d")]) == 2
    assert "c-empty: expected a results.json in every run folder" in capsys.readouterr().err
    assert cli(["results", "--root", str(tmp_path / "nowhere"), "--out", str(tmp_path / "d")]) == 2


def test_committed_docs_match_committed_results(capsys):
    root = REPO / "results"
    if not root.is_dir() or not any(p.is_dir() for p in root.iterdir()):
        pytest.skip("no committed results under results/")
    rc = main(["--root", str(root), "--out", str(REPO / "docs" / "results"), "--check"], PROG)
    assert rc == 0, "docs/results/ is out of date; run `fgo-studio results` and commit it: " + capsys.readouterr().err
