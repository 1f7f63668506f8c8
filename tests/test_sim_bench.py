"""`fgo-studio bench sim` runs end to end and ends with one JSON line."""

import json

from fgo_studio.sim.bench import main


def test_bench_sim_prints_table_then_json_last(capsys):
    rc = main(["--steps", "5", "--episodes", "0", "--json"], prog="fgo-studio bench sim")
    assert rc == 0
    out, err = capsys.readouterr()
    last = out.strip().splitlines()[-1]
    res = json.loads(last)
    assert res["task"] == "lift" and res["n_points"] == 512
    assert res["steps_per_s_no_render"] > 0 and res["steps_per_s_pointcloud"] > 0
    assert set(res["per_camera"]) == {"frontview", "robot0_eye_in_hand"}
    assert res["per_camera"]["frontview"]["points_in_box"] > 0
    assert "steps/s, no rendering" in err  # the table goes to stderr with --json
