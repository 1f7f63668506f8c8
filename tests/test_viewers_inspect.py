"""The Inspect tab for real: tiny DP3/FGO checkpoints trained here, an in-process studio, headless Chromium
(the browser test only; the others drive the panel in-process)."""

from __future__ import annotations

import io
import shutil
import time

import numpy as np
import pytest

from _inspect_helpers import INFERENCE_STEPS, train_tiny_pair
from tests._browser import chromium_page, needs_chromium, wait_until
from fgo_studio.frequency import dct


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp("inspect-ws")
    (root / "runs").mkdir()
    (root / "data").mkdir()
    ds, dp3, fgo = train_tiny_pair(root / "runs", dataset=None)
    shutil.move(ds, root / "data" / "ds.zarr")
    return root, str(root / "data" / "ds.zarr"), dp3, fgo


@pytest.fixture(scope="module")
def app(workspace):
    from viewers.studio.app import StudioApp

    studio = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=workspace[0])
    yield studio
    studio.close()


@pytest.fixture()
def page(app):
    # software WebGL on a shared 2-core machine is slow
    with chromium_page(app.url, (960, 720), default_timeout_ms=120_000, server=app.server) as pg:
        pg.get_by_role("tab", name="Inspect", exact=True).wait_for()
        yield pg


def text_field(page, label: str):
    return page.locator(f'xpath=//*[normalize-space(text())="{label}"]/ancestor::div[.//input][1]//input').first


def normalise_action(policy, x: np.ndarray) -> np.ndarray:
    import torch

    return policy.normalizer.normalize("action", torch.as_tensor(x, dtype=torch.float32)).numpy().astype(np.float64)


@needs_chromium
@pytest.mark.slow  # about 4 min on the shared 2-core machine (software WebGL makes every click slow)
def test_inspect_tab_in_the_browser(app, page, workspace, tmp_path):
    _, _, dp3, fgo = workspace
    ins = app.panel("Inspect")
    page.get_by_role("tab", name="Inspect", exact=True).click(force=True)
    for label, path in (("DP3 checkpoint path", dp3), ("FGO checkpoint path", fgo)):
        box = text_field(page, label)
        box.fill(path, force=True)
        box.press("Tab")
    wait_until(lambda: ins.dp3_picker.value == dp3 and ins.fgo_picker.value == fgo, what="the typed paths on the server")
    page.get_by_role("button", name="Compute traces", exact=True).click(force=True)
    wait_until(lambda: ins.traces is not None and not ins.computing, timeout=120, what="the traces")
    assert ins.last_error is None, ins.last_error
    tp = ins.traces
    assert tp.dp3.n_steps == tp.fgo.n_steps == INFERENCE_STEPS == ins.slider.max + 1
    assert tp.dp3.label == dp3 and tp.fgo.label == fgo
    np.testing.assert_array_equal(tp.dp3.normalised["x_t"][0], tp.fgo.normalised["x_t"][0])  # the same x_T

    # the shown spectrum is the DCT of the shown chunk (the plotted x_t, normalised)
    pair = ins._pairs[next(iter(ins._pairs))]
    chunk = ins.plots["fgo"]["chunks"].data
    xt_shown = np.stack([chunk[1]] + [np.zeros_like(chunk[1])] * 9, axis=1)  # dim 0 ("x") is shown
    want = dct(normalise_action(pair.fgo, xt_shown))[:, 0] ** 2
    x, bars_xt = ins.plots["fgo"]["dct"].data[:2]
    heights = bars_xt.reshape(-1, 8)[:, 1]  # one bar outline per index: 2 spectra x 4 corners
    np.testing.assert_allclose(heights, want, rtol=1e-4, atol=1e-9)

    # slider → server-side step, shown f_t / ω_t, path node positions
    before = ins.node_positions("fgo", "x0_hat")
    assert ins.step == 0 and "f_t = **3**" in ins.step_md.content
    thumb = page.get_by_role("slider").first
    thumb.focus()
    thumb.press("ArrowRight")
    wait_until(lambda: ins.step == 1, what="the server-side step to follow the slider")
    f1, w1 = int(tp.fgo.cutoffs[1]), float(tp.fgo.weights[1])
    assert f1 > 3 and 0 < w1 < 1
    assert f"f_t = **{f1}** · ω_t = **{w1:.3f}**" in ins.step_md.content
    wait_until(lambda: page.get_by_text(f"{w1:.3f}").count() >= 1, what="the new ω_t in the page")
    after = ins.node_positions("fgo", "x0_hat")
    np.testing.assert_allclose(after, tp.fgo.action["x0_hat"][1][:, :3], atol=1e-6)
    assert np.abs(after - before).max() > 1e-4
    page.get_by_role("button", name="Last step", exact=True).click(force=True)
    wait_until(lambda: ins.step == INFERENCE_STEPS - 1, what="Last step")
    assert "f_t = **16** · ω_t = **1.000**" in ins.step_md.content

    # the page is not blank and carries the tab's labels
    from PIL import Image

    png = page.screenshot(timeout=60_000, animations="disabled")
    (tmp_path / "inspect.png").write_bytes(png)
    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=np.float64)
    assert img.std() > 20.0
    for label in ("Compute traces", "Noise seed", "Numbers", "Save .rrd"):
        assert page.get_by_text(label, exact=True).count() >= 1, label

    # Save .rrd writes the shown traces
    out = workspace[0] / "traces" / "saved.rrd"  # client paths stay inside the workspace (viewers.studio.paths)
    ins.save_path.value = str(out)
    page.get_by_role("button", name="Save .rrd", exact=True).click(force=True)
    wait_until(lambda: out.exists(), what="the saved .rrd")


def test_untrained_weights_dataset_frame_cache_and_errors(app, workspace):
    _, ds, dp3, fgo = workspace
    ins = app.panel("Inspect")
    base = dict(dp3=None, fgo=None, source="dataset", dataset=ds, episode=1, frame=4, seed=5)
    tp = ins.request(**base).result(timeout=120)
    assert tp.dp3.label == tp.fgo.label == "untrained weights"
    assert "untrained weights" in ins.step_md.content and "untrained weights" in ins.numbers_md.content
    assert "episode 1 frame 4" in tp.observation.label
    n = ins.computed
    assert ins.request(**base).result(timeout=60) is tp and ins.computed == n  # cached: not recomputed
    assert ins.request(**{**base, "seed": 6}).result(timeout=120) is not tp and ins.computed == n + 1
    with pytest.raises(Exception):
        ins.request(dp3=fgo, fgo=dp3, source="dataset", dataset=ds, episode=0, frame=0, seed=0).result(timeout=60)
    assert "expected 'dp3'" in ins.last_error
    with pytest.raises(Exception):
        ins.request(dp3=dp3, fgo=fgo, source="dataset", dataset=ds, episode=0, frame=999, seed=0).result(timeout=60)
    assert "frame 999 out of range" in ins.last_error


def test_a_third_checkpoint_is_traced_beside_the_default_two(app, workspace):
    """Issue 21: Add checkpoint appends an entry (named after the checkpoint's method) that is traced
    from the same x_T, drawn in the scene and listed in every per-entry view."""
    from viewers.inspect.traces import CHUNKS

    _, ds, dp3, fgo = workspace
    ins = app.panel("Inspect")
    inputs = dict(dp3=dp3, fgo=fgo, source="dataset", dataset=ds, episode=0, frame=3, seed=7)
    ins.last_error = None  # an earlier test's deliberate error
    try:
        assert ins.remove_button.disabled and not ins.extras_md.visible
        assert ins.dp3_picker is ins.pickers["dp3"] and ins.fgo_picker is ins.pickers["fgo"]
        assert ins.dp3_picker.dropdown.label == "DP3 checkpoint" and ins.fgo_picker.dropdown.label == "FGO checkpoint"
        assert ins.add_checkpoint(fgo).result(timeout=60) == "fgo_2"  # the FGO entry is taken
        assert ins.extras == [("fgo_2", fgo)] and ins.inputs()["extra"] == [("fgo_2", fgo)]
        assert not ins.remove_button.disabled and "FGO 2" in ins.extras_md.content
        tp = ins.request(**inputs).result(timeout=180)
        assert ins.last_error is None, ins.last_error
        assert tp.names == ("dp3", "fgo", "fgo_2") and tp.reference is tp.dp3
        assert tp.fgo_2.label == fgo and tp.fgo_2.config.policy == "fgo"
        for t in tp.traces.values():  # all from the same x_T
            assert t.n_steps == INFERENCE_STEPS
            np.testing.assert_array_equal(t.normalised["x_t"][0], tp.dp3.normalised["x_t"][0])
        # the same weights from the same x_T and seed: the same chunks as the FGO entry
        np.testing.assert_allclose(tp.fgo_2.final_action, tp.fgo.final_action, atol=1e-5)

        # per-entry widgets: toggles, plots (branch outputs for methods with branches only), schedules
        assert list(ins.policy_toggles) == ["dp3", "fgo", "fgo_2"]
        assert ins.policy_toggles["fgo_2"].label == "Show FGO 2 paths"
        assert set(ins.plots["fgo_2"]) == {"chunks", "dct", "haar", "branches"} and "branches" not in ins.plots["dp3"]
        assert len(ins.schedule_plot.data) == 1 + 3 + 2 + 1  # x, f_t of each, ω_t·N of the two FGOs, marker

        # its paths are in the scene and follow the step
        handles = app.server.scene._handle_from_node_name
        for c in CHUNKS:
            for kind in ("path", "nodes"):
                assert f"/inspect/fgo_2/{c}/{kind}" in handles
        ins.set_step(2)
        wait_until(lambda: ins.step == 2, what="step 2")
        np.testing.assert_allclose(ins.node_positions("fgo_2", "x0_hat"), tp.fgo_2.action["x0_hat"][2][:, :3], atol=1e-6)
        np.testing.assert_allclose(ins.plots["fgo_2"]["chunks"].data[4], tp.fgo_2.action["x0_hat"][2][:, 0], atol=1e-6)
        assert handles["/inspect/fgo_2/x0_hat/nodes"].visible
        ins.policy_toggles["fgo_2"].value = False
        wait_until(lambda: not handles["/inspect/fgo_2/x0_hat/nodes"].visible, what="the FGO 2 paths hidden")
        assert handles["/inspect/fgo/x0_hat/nodes"].visible

        # the numbers, Haar table, band diagram and step line list it
        header = ins.numbers_md.content.splitlines()[0]
        assert header == "|  | DP3 | FGO | FGO 2 |"
        assert "‖x̂0 FGO 2 − DP3‖" in ins.numbers_md.content and "‖x̂0 FGO − DP3‖" in ins.numbers_md.content
        assert "| FGO 2 x̂0 |" in ins.haar_md.content
        assert "**FGO 2 bands at this step**" in ins.band_md.content and "DP3 bands" not in ins.band_md.content
        assert "FGO 2: t = " in ins.step_md.content

        # a fourth entry of the baseline's method; removing the extras returns to the default view
        assert ins.add_checkpoint(dp3).result(timeout=60) == "dp3_2"
        tp4 = ins.request(**inputs).result(timeout=180)
        assert tp4.names == ("dp3", "fgo", "fgo_2", "dp3_2") and "branches" not in ins.plots["dp3_2"]
        assert ins.policy_toggles["fgo_2"].value is False  # kept through the rebuild
        ins.remove_extras()
        tp2 = ins.request(**inputs).result(timeout=180)
        assert tp2.names == ("dp3", "fgo") and list(ins.plots) == ["dp3", "fgo"]
        assert "/inspect/fgo_2/x0_hat/path" not in handles and "/inspect/dp3_2/x0_hat/path" not in handles
        assert ins.numbers_md.content.splitlines()[0] == "|  | DP3 | FGO |"
    finally:
        ins.remove_extras()
    with pytest.raises(Exception):
        ins.add_checkpoint(str(workspace[0] / "missing.pt")).result(timeout=60)
    assert "checkpoint not found" in ins.last_error and ins.extras == []


def test_playback_keeps_its_rate_while_traces_compute(app):
    sim, ins = app.panel("Simulation"), app.panel("Inspect")
    sim.stop()

    def hold_pose_episode() -> None:  # no expert: the arm holds its pose for the whole 200-step episode
        sim.reset(2)
        sim.expert, sim.expert_error = None, "held for the test"

    app.worker.submit(hold_pose_episode).result(timeout=60)

    def rate(seconds: float) -> float:
        t0, s0 = time.monotonic(), sim.t
        time.sleep(seconds)
        return (sim.t - s0) / (time.monotonic() - t0)

    sim.play()
    try:
        idle = rate(1.0)
        t0, s0, c0 = time.monotonic(), sim.t, ins.computed
        futs = [ins.request(dp3=None, fgo=None, source="sim", dataset=None, episode=0, frame=0, seed=100 + i) for i in range(2)]
        for f in futs:
            f.result(timeout=120)
        busy = (sim.t - s0) / (time.monotonic() - t0)
        assert ins.computed == c0 + 2
        assert sim.playing, "the rollout ended during the measurement"
    finally:
        sim.stop()
    print(f"playback {idle:.1f} Hz idle, {busy:.1f} Hz while two traces were computed")
    assert idle > 3.0, f"playback did not run ({idle:.1f} Hz)"
    # On the sim worker the traces would stop playback for their whole duration (rate ≈ idle ×
    # (1 − trace share) ≈ a third here); on the compute worker only GIL and CPU sharing remain.
    assert busy >= 0.5 * idle, f"playback fell from {idle:.1f} Hz to {busy:.1f} Hz while traces were computed"


def test_entry_names_labels_and_colours():
    from fgo_studio.registry import method_color
    from viewers.inspect.plots import entry_colors, entry_label, unique_entry_name

    assert unique_entry_name("fgo", ["dp3", "fgo"]) == "fgo_2"
    assert unique_entry_name("fgo", ["dp3", "fgo", "fgo_2"]) == "fgo_3"
    assert unique_entry_name("dp3", ["fgo"]) == "dp3"
    assert entry_label("dp3", "dp3") == "DP3" and entry_label("fgo_2", "fgo") == "FGO 2"
    assert entry_label("smooth", "fgo") == "FGO (smooth)"
    colors = entry_colors([("dp3", "dp3"), ("fgo", "fgo"), ("fgo_2", "fgo")])
    assert colors["dp3"] == method_color("dp3") and colors["fgo"] == method_color("fgo")
    assert colors["fgo_2"] != colors["fgo"] and all(b >= a for a, b in zip(colors["fgo"], colors["fgo_2"]))  # lighter
