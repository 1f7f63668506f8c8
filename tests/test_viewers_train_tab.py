"""The Train tab for real: a studio on an empty workspace, headless Chromium, real job processes.

- Quickstart (2 demonstrations, 4 steps per policy) makes a dataset and two finished trainings
  whose checkpoints the Inspect tab then lists, without a reload.
- The form starts a training whose progress bar advances and whose loss plot gains points;
  Cancel (clicked in the page) ends it as cancelled.
- A job submitted from outside the studio (as ``fgo-studio`` commands do) appears in the list.
"""

from __future__ import annotations

import sys

import pytest

from tests._browser import chromium_page, needs_chromium, press, set_input, wait_until

pytestmark = needs_chromium


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from viewers.studio.app import StudioApp

    studio = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path_factory.mktemp("ws"))
    yield studio
    for r in studio.ctx.jobs.list():  # leave no worker behind
        if r.state in ("queued", "running"):
            studio.ctx.jobs.cancel(r.id)
    studio.close()


@pytest.fixture(scope="module")
def page(app):
    # software WebGL on a busy 2-core machine
    with chromium_page(app.url, (1100, 800), default_timeout_ms=90_000) as pg:
        pg.get_by_role("tab", name="Train", exact=True).wait_for()
        wait_until(lambda: len(app.server.get_clients()) == 1, what="the browser to connect")
        press(pg, "Train", role="tab")
        pg.get_by_role("button", name="Start Quickstart").wait_for(timeout=30_000)
        yield pg


def test_a_job_from_the_cli_shows_up(app, page):
    from trainers.jobs.manager import JobManager

    cli = JobManager(app.ctx.runs_dir)  # another manager on the same folder, as the CLI makes one
    cli.submit("command", {"argv": [sys.executable, "-c", "pass"]}, name="from-the-cli")
    train = app.panel("Train")
    wait_until(lambda: "from-the-cli" in train.rows and train.records["from-the-cli"].state == "finished", timeout=60,
               what="the CLI's job to be listed as finished")
    page.get_by_text("from-the-cli").first.wait_for(timeout=30_000)
    assert train.rows["from-the-cli"].bar.value == 100.0


@pytest.mark.slow
@pytest.mark.timeout(1500)  # three worker processes start one after another; about 3 min on an idle 2-core CPU
def test_quickstart_then_form_training_with_live_loss_and_cancel(app, page):
    train, inspect = app.panel("Train"), app.panel("Inspect")
    assert not inspect.fgo_picker.candidates()
    set_input(page, train.qs_episodes, "Demos", "2", 2)
    set_input(page, train.qs_steps, "Steps per policy", "4", 4)
    press(page, "Start Quickstart")

    def quickstart_done() -> bool:
        recs = [r for r in train.records.values() if r.id.startswith("qs-")]
        return len(recs) == 3 and all(r.state in ("finished", "failed", "cancelled") for r in recs)

    wait_until(quickstart_done, timeout=600, what="the Quickstart's three jobs to end")  # each training ends with 5 Lift episodes
    qs = {r.id.rsplit("-", 1)[1]: r for r in train.records.values() if r.id.startswith("qs-")}
    assert {k: r.state for k, r in qs.items()} == {"data": "finished", "dp3": "finished", "fgo": "finished"}, \
        {k: r.error for k, r in qs.items()}
    assert train.tracks[qs["data"].id].step == 2 and train.tracks[qs["fgo"].id].loss[-1][0] == 4
    # the closing line: success of each, where they are, the disk taken, "open Inspect" (also in the page)
    wait_until(lambda: "Open **Inspect**" in train.qs_summary.content, what="the Quickstart's summary line")
    summary = train.qs_summary.content
    assert "**DP3** success" in summary and "**FGO** success" in summary and "checkpoints/latest.pt" in summary
    assert train.quickstart.done and train.quickstart.disk > 0 and "disk " in summary
    wait_until(lambda: page.get_by_text("to compare their denoising", exact=False).count() >= 1, timeout=60,
               what="the summary line in the page")
    # Inspect lists the new checkpoints without a reload
    wait_until(lambda: any(qs["fgo"].id in o for o in inspect.fgo_picker.dropdown.options), what="Inspect to list the checkpoints")
    assert any(qs["dp3"].id in o for o in inspect.dp3_picker.dropdown.options)

    # the form: a longer training on the Quickstart's dataset; progress and loss arrive live
    from trainers.run_folder import read_json

    out = read_json(f"{qs['data'].run_dir}/spec.json")["config"]["out"]
    wait_until(lambda: any(out.endswith(o) for o in train.f_dataset.dropdown.options if o != "(none)"),
               what="the new dataset in the form's list")
    set_input(page, train.f_name, "Job name", "form-job", "form-job")
    set_input(page, train.f_steps, "Steps", "5000", 5000)
    train.f_dataset.select(out)
    press(page, "Start training")
    wait_until(lambda: "form-job" in train.records and train.records["form-job"].state == "running", timeout=60,
               what="the form's job to run")
    wait_until(lambda: train.plot_job.value == "form-job", what="the plot to follow the running training")
    wait_until(lambda: len(train.tracks["form-job"].loss) >= 2, timeout=400, what="two loss points")
    n0, bar0 = len(train.loss_plot.data[0]), train.rows["form-job"].bar.value
    wait_until(lambda: len(train.tracks["form-job"].loss) >= 4, timeout=400, what="more loss points")
    wait_until(lambda: len(train.loss_plot.data[0]) > n0 and train.rows["form-job"].bar.value > bar0, timeout=30,
               what="the loss plot and the progress bar to advance")
    assert train.tracks["form-job"].eta_s(train.records["form-job"].started) > 0
    # Cancel, clicked in the job's row
    page.get_by_role("button", name="Cancel form-job", exact=True).click(force=True)
    wait_until(lambda: train.records["form-job"].state == "cancelled", timeout=90, what="the cancel to take effect")
    wait_until(lambda: not train.rows["form-job"].resume.disabled, what="Resume to be offered")


def test_form_errors_come_from_the_config_checks(app, page):
    from fgo_studio.errors import ConfigError

    train = app.panel("Train")
    with pytest.raises(ConfigError, match="choose a dataset"):
        train.start_training({**train.form_config(), "dataset": ""})
    with pytest.raises(ConfigError, match="outside the workspace"):  # typed paths stay inside the workspace
        train.start_training({**train.form_config(), "dataset": str(app.ctx.workspace.parent)})
    ds = app.ctx.data_dir / "exists"
    ds.mkdir(exist_ok=True)
    with pytest.raises(ConfigError, match="steps must be >= 1"):
        train.start_training({**train.form_config(), "dataset": str(ds), "steps": 0})
    assert {k: train.form_config()[k] for k in ("f_base", "p_base", "kfc_beta", "guidance_schedule")} == {
        "f_base": 3, "p_base": 0.2, "kfc_beta": 0.5, "guidance_schedule": "linear"}  # docs/method.md defaults in the form
    with pytest.raises(ConfigError, match=r"p_base must be in \[0, 1\]"):
        train.start_training({**train.form_config(), "dataset": str(ds), "p_base": 1.5})
    # through the page: the message reaches the status line
    set_input(page, train.f_batch, "Batch size", "0", 0)
    train.f_dataset.select(str(ds))
    press(page, "Start training")
    wait_until(lambda: train.last_error is not None and "batch_size must be >= 1" in train.last_error, what="the error in the tab")
    set_input(page, train.f_batch, "Batch size", "64", 64)
