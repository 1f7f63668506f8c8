"""Textured geoms get their texture's mean colour, so Lift's cube stands out from the table.

The unit test reads the colours from the model. The browser test builds the real mjviser scene
in a real viser server, renders it in headless Chromium, projects the cube's centre and a table
point beside it with the browser's own camera, and compares those pixels: before recolouring the
cube is as white as the table, after it the two differ clearly.
"""

from __future__ import annotations

import io
import os
import time

import numpy as np
import pytest

from tests._browser import CHROMIUM, chromium_page, wait_until

CUBE_GEOM = "cube_g0_vis"
TABLE_GEOM = "table_visual"


@pytest.fixture(scope="module")
def env():
    os.environ.setdefault("MUJOCO_GL", "egl")
    from fgo_studio.sim import make_env

    e = make_env("lift", obs_mode="lowdim", seed=0)
    e.reset(seed=0)
    yield e
    e.close()


def geom_id(model, name: str) -> int:
    import mujoco

    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_cube_gets_its_wood_colour_and_the_sim_model_is_untouched(env):
    from viewers.studio.scene_colors import flat_texture_colors, scene_model

    model = env.raw.sim.model._model
    cube, table = geom_id(model, CUBE_GEOM), geom_id(model, TABLE_GEOM)
    colors = flat_texture_colors(model)
    assert cube in colors and table in colors
    r, g, b, a = colors[cube]
    assert r > 0.5 and r > g + 0.3 and r > b + 0.3 and a == 1.0  # red wood
    assert colors[table][:3].min() > 0.9  # white ceramic
    # the robot's UV-textured / plain-coloured meshes are left to mjviser
    assert not [gid for gid in colors if model.geom(gid).name.startswith("robot0")]
    matid = int(model.geom_matid[cube])
    copy = scene_model(model)
    assert int(copy.geom_matid[cube]) == -1 and np.allclose(copy.geom_rgba[cube], colors[cube])
    assert int(model.geom_matid[cube]) == matid and np.allclose(model.mat_rgba[matid], 1.0)  # the sim's model is unchanged


def project(client, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Pixel coordinates ``(n, 2)`` (x right, y down) of world points seen by ``client``'s camera.

    viser's camera frame is OpenCV's (x right, y down, z forward); ``fov`` is the vertical one.
    """
    from scipy.spatial.transform import Rotation

    cam = client.camera
    w, h = size
    qw, qx, qy, qz = cam.wxyz
    R = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()  # world from camera
    pc = (points - np.asarray(cam.position)) @ R
    f = (h / 2) / np.tan(cam.fov / 2)
    return np.stack([w / 2 + f * pc[:, 0] / pc[:, 2], h / 2 + f * pc[:, 1] / pc[:, 2]], axis=1)


@pytest.mark.slow  # two scene builds and a software-WebGL page: about 40 s on an idle 2-core CPU
def test_cube_is_visible_on_the_table_in_the_browser(env):
    import viser
    from mjviser import ViserMujocoScene
    from PIL import Image

    from viewers.studio.scene_colors import recolor_scene

    if not os.path.exists(CHROMIUM):
        pytest.skip("Debian chromium is not installed (scripts/setup.sh)")
    model, data = env.raw.sim.model._model, env.raw.sim.data._data
    cube_pos = np.array(data.geom_xpos[geom_id(model, CUBE_GEOM)])
    table_pt = cube_pos + np.array([0.0, 0.09, -float(model.geom_size[geom_id(model, CUBE_GEOM)][2])])  # table top beside the cube
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        server.gui.configure_theme(control_layout="fixed")  # the panel beside the canvas, not over it
        server.initial_camera.position = tuple(cube_pos + np.array([0.45, -0.35, 0.35]))
        server.initial_camera.look_at = tuple(cube_pos)
        scene = ViserMujocoScene(server, model, num_envs=1)  # the simulator's model, as mjviser draws it
        scene.camera_tracking_enabled = False
        scene.geom_groups_visible = [g == 1 for g in range(6)]
        scene.site_groups_visible = [False] * 6
        with scene._update_lock:
            scene._sync_visibilities()
        scene.update_from_mjdata(data)
        with chromium_page(f"http://127.0.0.1:{server.get_port()}", (900, 480), server=server) as page:
            client = next(iter(server.get_clients().values()))

            def pixels() -> tuple[np.ndarray, np.ndarray]:
                page.wait_for_timeout(1500)  # software WebGL: let the new meshes render
                box = page.locator("canvas").first.bounding_box()  # page.screenshot: no wait for a "stable" canvas
                png = page.screenshot(clip=box, timeout=60_000)
                img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)
                (cx, cy), (tx, ty) = project(client, np.stack([cube_pos, table_pt]), (img.shape[1], img.shape[0])).round().astype(int)
                patch = lambda x, y: img[y - 2 : y + 3, x - 2 : x + 3].reshape(-1, 3).mean(0)  # noqa: E731
                return patch(cx, cy), patch(tx, ty)

            wait_until(lambda: client.camera.fov > 0, what="the browser camera")
            # Software WebGL may need longer than one wait to draw new meshes: take frames until
            # the scene stops changing (before) or the recolouring shows (after), up to a minute.
            cube_before, table_before = pixels()
            for _ in range(20):
                again = pixels()
                if np.abs(again[0] - cube_before).max() < 3 and np.abs(again[1] - table_before).max() < 3:
                    break
                cube_before, table_before = again
            assert recolor_scene(scene) >= 2
            scene.update_from_mjdata(data)
            cube_after, table_after = pixels()
            deadline = time.monotonic() + 60
            while np.abs(cube_after - table_after).max() <= 60 and time.monotonic() < deadline:
                cube_after, table_after = pixels()
    finally:
        server.stop()
    assert np.abs(cube_before - table_before).max() < 40  # untextured: the cube is as white as the table
    assert np.abs(cube_after - table_after).max() > 60  # recoloured: it stands out
    assert cube_after[0] > cube_after[1] + 30 and cube_after[0] > cube_after[2] + 30  # and it is red
