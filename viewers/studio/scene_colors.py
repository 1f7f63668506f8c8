"""Colours for textured geoms that mjviser would draw untextured.

mjviser draws a texture only on a mesh geom with UV coordinates (a 2-D texture) or on a mesh
without them (a 6-face cube map). Every primitive geom (box, cylinder, plane, …) gets its
material's flat ``rgba``, and robosuite's textured materials are white: Lift's wooden cube comes
out white on a white table. For those geoms this module computes the colour MuJoCo's own
renderer would show on average, the material ``rgba`` times the mean texel of its texture
(``MjModel.tex_data``), and writes it as the geom's own colour in a *copy* of the model. The
simulator's model is never changed (its camera renders and point clouds stay as they are).
"""

from __future__ import annotations

import mujoco
import numpy as np

_ROLES = (int(mujoco.mjtTextureRole.mjTEXROLE_RGB), int(mujoco.mjtTextureRole.mjTEXROLE_RGBA))


def texture_id(model: mujoco.MjModel, matid: int) -> int:
    """The colour texture of material ``matid`` (RGB role, else RGBA role), or -1."""
    for role in _ROLES:
        tid = int(model.mat_texid[matid, role])
        if tid >= 0:
            return tid
    return -1


MAX_TEXELS = 1 << 16
"""Texels averaged per texture at most (an even stride over larger ones; Lift's are up to 2.1 M)."""


def texture_mean_rgb(model: mujoco.MjModel, texid: int) -> np.ndarray:
    """Mean colour ``(3,)`` in [0, 1] of texture ``texid`` (grey for 1 channel).

    Textures above :data:`MAX_TEXELS` texels are averaged over an even stride of them.
    """
    w, h, nc = int(model.tex_width[texid]), int(model.tex_height[texid]), int(model.tex_nchannel[texid])
    adr = int(model.tex_adr[texid])
    texels = np.asarray(model.tex_data[adr : adr + w * h * nc]).reshape(-1, nc)
    stride = max(1, len(texels) // MAX_TEXELS)
    mean = texels[::stride].mean(axis=0, dtype=np.float64) / 255.0
    return np.repeat(mean[:1], 3) if nc < 3 else mean[:3]


def _mjviser_draws_texture(model: mujoco.MjModel, geom: int, texid: int) -> bool:
    """Whether mjviser's mesh conversion shows this texture itself (its paths 1 and 2)."""
    if int(model.geom_type[geom]) != int(mujoco.mjtGeom.mjGEOM_MESH):
        return False
    mesh = int(model.geom_dataid[geom])
    has_uv = mesh >= 0 and int(model.mesh_texcoordnum[mesh]) > 0
    if has_uv:
        return int(model.tex_nchannel[texid]) in (1, 3, 4)
    return int(model.tex_type[texid]) == int(mujoco.mjtTexture.mjTEXTURE_CUBE) and int(model.tex_height[texid]) == 6 * int(model.tex_width[texid])


def flat_texture_colors(model: mujoco.MjModel) -> dict[int, np.ndarray]:
    """``{geom id: rgba (4,) in [0, 1]}`` for textured geoms that mjviser would draw flat.

    The colour is the material ``rgba`` times the texture's mean colour (alpha from the material).
    Heightfields are left out (mjviser samples their texture itself).
    """
    out: dict[int, np.ndarray] = {}
    means: dict[int, np.ndarray] = {}
    for g in range(model.ngeom):
        matid = int(model.geom_matid[g])
        if matid < 0 or int(model.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_HFIELD):
            continue
        tid = texture_id(model, matid)
        if tid < 0 or _mjviser_draws_texture(model, g, tid):
            continue
        if tid not in means:
            means[tid] = texture_mean_rgb(model, tid)
        rgba = np.array(model.mat_rgba[matid], dtype=np.float64)
        rgba[:3] *= means[tid]
        out[g] = np.clip(rgba, 0.0, 1.0)
    return out


def scene_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of ``model`` whose flat-drawn textured geoms carry their texture's mean colour.

    Pass it to ``ViserMujocoScene`` instead of the simulator's model; body poses still come from
    the simulator's ``MjData`` (same bodies, same order). Geoms get ``geom_rgba`` and lose their
    material in the copy, since mjviser prefers the material's colour to the geom's.
    """
    import copy

    out = copy.copy(model)  # MjModel.__copy__ is a deep copy of the model's buffers
    for g, rgba in flat_texture_colors(model).items():
        out.geom_rgba[g] = rgba
        out.geom_matid[g] = -1
    return out


def recolor_scene(scene) -> int:
    """Rebuild an already built ``mjviser.ViserMujocoScene`` with :func:`scene_model`'s colours.

    Returns the number of geoms recoloured (0: nothing was rebuilt). Building the scene from
    :func:`scene_model` in the first place is cheaper; this is for a scene someone else built.
    """
    colors = flat_texture_colors(scene.mj_model)
    if not colors:
        return 0
    recolored = scene_model(scene.mj_model)
    with scene._update_lock:  # mjviser has no public model setter; its rebuild reads these two
        scene.mj_model = recolored
        scene.mj_data = mujoco.MjData(recolored)
        scene.rebuild_visual_handles()
    return len(colors)
