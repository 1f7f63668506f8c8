"""The light scene (``fgo-studio studio --light-scene``, Display ▸ Light scene): no shadows, no
environment map, no floor grid, collision meshes in place of fine visual meshes.

Fast: the option's plumbing (CLI flag, URL, the body choice on a tiny MJCF model, the switch on a
real viser server with mjviser's scene). Slow: the real studio started with the light scene and
opened in headless Chromium (software WebGL), which reports its software renderer to the server.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tests._browser import chromium_page, needs_chromium, wait_until

# body "arm": a fine mesh (8 vertices) in group 1 and a collision box in group 0 -> shown coarse;
# body "bare": a fine mesh without collision geoms -> kept; "floor": a plane (viser's grid), "wall": the arena
# (another colour: mjviser batches bodies of identical geometry into one handle)
TINY = """
<mujoco>
  <asset><mesh name="cube" vertex="0 0 0 1 0 0 0 1 0 1 1 0 0 0 1 1 0 1 0 1 1 1 1 1" scale="0.1 0.1 0.1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" group="1"/>
    <geom name="wall" type="box" size="1 0.01 0.5" pos="0 1 0.5" group="1"/>
    <body name="arm" pos="0 0 0.5"><freejoint/>
      <geom name="arm_vis" type="mesh" mesh="cube" group="1" contype="0" conaffinity="0"/>
      <geom name="arm_col" type="box" size="0.05 0.05 0.05" group="0" rgba="0 0.5 0 1"/>
    </body>
    <body name="bare" pos="0.3 0 0.5"><freejoint/>
      <geom name="bare_vis" type="mesh" mesh="cube" group="1" rgba="0.2 0.2 0.8 1"/>
    </body>
  </worldbody>
</mujoco>
"""


def _last(server, cls_name: str):
    """The latest buffered message of class ``cls_name`` (what a browser connecting now receives)."""
    buf = server._websock_server._broadcast_buffer
    msgs = [m for _, m in sorted(buf.message_from_id.items()) if type(m).__name__ == cls_name]
    return msgs[-1] if msgs else None


def test_cli_flag_and_light_url():
    import tyro

    from viewers.studio.command import StudioConfig
    from viewers.studio.light_scene import LIGHT_DPR, light_url

    assert tyro.cli(StudioConfig, args=["--light-scene"]).light_scene is True
    assert tyro.cli(StudioConfig, args=[]).light_scene is False
    assert light_url("http://127.0.0.1:8080") == f"http://127.0.0.1:8080/?fixedDpr={LIGHT_DPR:g}"
    assert light_url("https://h:9/?token=abc", 0.75) == "https://h:9/?token=abc&fixedDpr=0.75"
    assert light_url("http://h:9/?fixedDpr=2&token=t", 0.5) == "http://h:9/?token=t&fixedDpr=0.5"


def test_coarse_bodies_and_the_switch_on_a_real_scene():
    import viser
    from mjviser import ViserMujocoScene

    from viewers.studio import light_scene as ls

    model = mujoco.MjModel.from_xml_string(TINY)
    arm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "arm")
    assert ls.coarse_bodies(model) == {}  # 8 vertices are not fine at the default threshold
    bodies = ls.prepare_model(model, threshold=4)
    assert bodies == {arm: 8}  # "bare" has no collision geom to show instead
    col = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "arm_col")
    np.testing.assert_allclose(model.geom_rgba[col], ls.COARSE_RGBA)

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = ViserMujocoScene(server, model, num_envs=1)
        scene.camera_tracking_enabled = False  # as the studio: world coordinates
        scene.geom_groups_visible = [g == 1 for g in range(6)]
        with scene._update_lock:
            scene._sync_visibilities()
        light = ls.LightScene(server, scene, bodies)
        vis, coll = light.mesh_handles(ls.VISUAL_GROUP), light.mesh_handles(ls.COLLISION_GROUP)
        assert len(vis) == 1 and len(coll) == 1 and vis[0].visible and not coll[0].visible
        assert [h.visible for h in light.floor_handles()] == [True, True]  # the grid and the wall
        full_vertices = light.drawn_vertices()
        assert full_vertices == 16  # the two cubes

        light.apply(True)
        assert light.enabled and not vis[0].visible and coll[0].visible
        assert [h.visible for h in light.floor_handles()] == [False, False]
        assert light.drawn_vertices() == 8  # only "bare"'s cube; "arm" shows its box
        assert _last(server, "EnableLightsMessage").cast_shadow is False
        assert _last(server, "EnvironmentMapMessage").hdri_data is None
        assert ls.AMBIENT_NODE in server.scene._handle_from_node_name

        data = mujoco.MjData(model)  # the arm moves while its visual mesh is hidden (mjviser skips hidden handles)
        data.qpos[:3] = (0.7, -0.2, 0.4)
        mujoco.mj_kinematics(model, data)
        scene.update_from_mjdata(data)
        np.testing.assert_allclose(coll[0].batched_positions[0], data.xpos[arm], atol=1e-6)
        light.apply(False)  # back to the full scene: the visual mesh where the arm is now, not where it was
        assert vis[0].visible and not coll[0].visible and light.drawn_vertices() == full_vertices
        np.testing.assert_allclose(vis[0].batched_positions[0], data.xpos[arm], atol=1e-6)
        assert _last(server, "EnableLightsMessage").cast_shadow is True
        assert _last(server, "EnvironmentMapMessage").hdri_data is not None
        assert ls.AMBIENT_NODE not in server.scene._handle_from_node_name
    finally:
        server.stop()


def test_detect_script_names_the_button_and_viser_renderers():
    from viewers.studio.light_scene import SOFTWARE_BUTTON, SOFTWARE_RENDERERS, detect_html

    html = detect_html()
    assert html.startswith("<img ") and "onerror=" in html and '"' not in html.split('onerror="', 1)[1][:-2]
    assert SOFTWARE_BUTTON in html and all(s in html for s in SOFTWARE_RENDERERS)


@needs_chromium
@pytest.mark.slow  # software WebGL parses the scene's meshes: ~30-100 s on a loaded 2-core machine
def test_studio_starts_light_and_the_browser_reports_software_webgl(tmp_path):
    from viewers.panels.simulation import SimulationPanel
    from viewers.studio.app import StudioApp
    from viewers.studio.light_scene import AMBIENT_NODE, light_url

    app = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path / "ws",
                    panels=[SimulationPanel], light_scene=True)
    try:
        light = app.light
        assert light.enabled and app.light.checkbox.value is True
        assert light.drawn_vertices() < 10_000  # the Panda's collision meshes (~7.9 k), not its 345 k visual ones
        assert all(not h.visible for h in light.mesh_handles(1)) and all(h.visible for h in light.mesh_handles(0))
        assert len(light.bodies) >= 9  # 8 Panda links incl. the base, the hand (the pedestal too)
        assert _last(app.server, "EnableLightsMessage").cast_shadow is False
        assert _last(app.server, "EnvironmentMapMessage").hdri_data is None
        with chromium_page(light_url(app.url), (960, 640), server=app.server, default_timeout_ms=120_000) as page:
            page.get_by_role("button", name="Reset").wait_for()
            # the page script found SwiftShader and clicked the hidden button: the notice is for the full scene only
            wait_until(lambda: light.software_reports >= 1, timeout=60, what="the software-WebGL report")
            assert "swiftshader" in (page.evaluate("() => window.__fgoRenderer") or "")
            assert light.notice.visible is False  # already light
            assert page.get_by_role("button", name="webgl:software").is_visible() is False
            # the Display checkbox switches the whole scene back; in this software browser the notice shows
            light.checkbox.value = False
            assert not light.enabled and light.drawn_vertices() > 300_000 and AMBIENT_NODE not in app.server.scene._handle_from_node_name
            assert _last(app.server, "EnableLightsMessage").cast_shadow is True
            assert light.notice.visible is True
            page.get_by_text("software rendering detected").first.wait_for(state="visible", timeout=60_000)
            light.checkbox.value = True
            assert light.notice.visible is False and light.enabled
    finally:
        app.close()
