"""The light scene: a 3-D view a software-rendered browser (SwiftShader, llvmpipe) can keep up with.

What the full scene costs a browser without a GPU, and what the light scene does about it
(figures: ``docs/notebook/2026-12-18-light-scene.md``):

- **Shadows.** viser's default key light is a cascaded directional light with 3 shadow cascades:
  every frame draws the scene 3 more times into shadow maps and filters them per pixel
  (``shadows="percentage"``). Light: ``configure_default_lights(cast_shadow=False)``.
- **Reflections.** mjviser sets viser's environment map (the "warehouse" HDRI, intensity 0.8):
  image-based lighting sampled per pixel of every standard material. Light: no environment map
  (``configure_environment_map(hdri=None)``) and an ambient light in its place
  (:data:`AMBIENT_INTENSITY`), so the unlit sides are not black.
- **Fine meshes.** robosuite's Panda draws 345 k mesh vertices in its visual group (1) and
  7.3 k in its collision group (0). Every body whose visual meshes hold more than
  :data:`FINE_MESH_VERTICES` vertices and that has collision geoms shows those instead (the
  links, the hand, the base and the pedestal); the collision geoms of those bodies are coloured
  :data:`COARSE_RGBA` in the scene's model copy (robosuite colours them green and blue), which
  changes nothing in the full scene (group 0 is hidden there).
- **The floor and the walls.** mjviser draws MuJoCo's floor plane as viser's infinite grid (a
  shader over much of the view) and robosuite's arena walls (the world body's own visual boxes)
  behind the table; together they cover most pixels of the view. The light scene hides both.
- **Pixel ratio.** viser has no server-side setting; its client reads ``?fixedDpr=`` from the
  URL (``DevSettingsStore.ts``), which also turns off its adaptive pixel ratio. The studio
  prints the light scene's URL with ``fixedDpr=`` :data:`LIGHT_DPR` (:func:`light_url`).
  Anti-aliasing cannot be changed: viser's ``<Canvas>`` takes react-three-fiber's default
  (``antialias: true``) and no message or URL parameter sets it.

**Software WebGL detection.** viser's client detects a software renderer (``BrowserWarning.tsx``:
the unmasked renderer string contains "swiftshader", "llvmpipe", "softpipe" or "software") and
shows its own notification, but tells the server nothing. The studio adds the same check as a
page script (an image's ``onerror`` in an ``add_html`` element, as the tab bridge of
:mod:`viewers.studio.tab_layers` does) that clicks a hidden button; the server then shows the
one-line notice :data:`SOFTWARE_NOTICE` above the tabs (the scene is shared by every browser, so
the studio does not switch it by itself).
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

import mujoco

if TYPE_CHECKING:
    import viser

log = logging.getLogger(__name__)

__all__ = ["AMBIENT_INTENSITY", "COARSE_RGBA", "FINE_MESH_VERTICES", "LIGHT_DPR", "LightScene", "SOFTWARE_BUTTON",
           "SOFTWARE_NOTICE", "coarse_bodies", "detect_html", "light_url", "prepare_model"]

FINE_MESH_VERTICES = 2000
"""A body whose visual (group 1) meshes hold more vertices than this shows its collision geoms."""
COARSE_RGBA = (0.78, 0.78, 0.80, 1.0)
"""Colour of the collision geoms shown in place of fine meshes (the Panda's light grey)."""
AMBIENT_INTENSITY = 1.2
"""Intensity of the ambient light that stands in for the environment map."""
ENVIRONMENT_HDRI = "warehouse"
ENVIRONMENT_INTENSITY = 0.8
"""The full scene's environment map, as mjviser sets it (``_DEFAULT_ENVIRONMENT_INTENSITY``)."""
LIGHT_DPR = 0.5
"""Pixel ratio of the light scene's URL (``?fixedDpr=``): a quarter of the pixels at ratio 1."""
AMBIENT_NODE = "/light_scene/ambient"
VISUAL_GROUP, COLLISION_GROUP = 1, 0
SOFTWARE_BUTTON = "webgl:software"
"""Label of the hidden button the page script clicks when the browser renders WebGL in software."""
SOFTWARE_NOTICE = "⚠ software rendering detected: try the light scene (Display ▸ Light scene)"
SOFTWARE_RENDERERS = ("swiftshader", "llvmpipe", "softpipe", "software")
"""Renderer substrings viser's client calls software rendering (``BrowserWarning.tsx``)."""


def coarse_bodies(model: mujoco.MjModel, threshold: int = FINE_MESH_VERTICES) -> dict[int, int]:
    """``{body id: visual mesh vertices}`` of the bodies the light scene draws with collision geoms:
    more than ``threshold`` vertices in their group-1 meshes and at least one visible group-0 geom."""
    verts: dict[int, int] = {}
    has_collision: set[int] = set()
    for g in range(model.ngeom):
        b, group = int(model.geom_bodyid[g]), int(model.geom_group[g])
        if model.geom_rgba[g, 3] == 0:
            continue
        if group == COLLISION_GROUP:
            has_collision.add(b)
        elif group == VISUAL_GROUP and int(model.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_MESH):
            verts[b] = verts.get(b, 0) + int(model.mesh_vertnum[model.geom_dataid[g]])
    return {b: n for b, n in verts.items() if n > threshold and b in has_collision}


def prepare_model(model: mujoco.MjModel, threshold: int = FINE_MESH_VERTICES) -> dict[int, int]:
    """Colour the collision geoms of :func:`coarse_bodies` (``threshold`` as there) :data:`COARSE_RGBA`
    in ``model`` (the scene's copy, before mjviser builds from it); return those bodies."""
    bodies = coarse_bodies(model, threshold)
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) in bodies and int(model.geom_group[g]) == COLLISION_GROUP and model.geom_rgba[g, 3] > 0:
            model.geom_rgba[g] = COARSE_RGBA
    return bodies


def light_url(url: str, dpr: float = LIGHT_DPR) -> str:
    """``url`` with ``fixedDpr=dpr`` in its query (the other parameters, the token, kept)."""
    parts = urlsplit(url)
    query = [(k, v) for k, v in parse_qsl(parts.query) if k != "fixedDpr"] + [("fixedDpr", f"{dpr:g}")]
    path = parts.path or "/"
    return urlunsplit((parts.scheme, parts.netloc, path, urlencode(query), parts.fragment))


def detect_html() -> str:
    """A one-shot page script (an image's ``onerror``; viser's ``innerHTML`` runs no ``<script>``)
    that reads WebGL's unmasked renderer and clicks the :data:`SOFTWARE_BUTTON` when it is a
    software one."""
    names = "[" + ",".join(f"'{s}'" for s in SOFTWARE_RENDERERS) + "]"
    js = (
        "if(!window.__fgoSoftGL){window.__fgoSoftGL=1;"
        "var r='';try{var c=document.createElement('canvas');var gl=c.getContext('webgl2')||c.getContext('webgl');"
        "var d=gl&&gl.getExtension('WEBGL_debug_renderer_info');if(d)r=String(gl.getParameter(d.UNMASKED_RENDERER_WEBGL)).toLowerCase();"
        "var lc=gl&&gl.getExtension('WEBGL_lose_context');if(lc)lc.loseContext();}catch(e){}window.__fgoRenderer=r;"
        f"if({names}.some(function(s){{return r.indexOf(s)>=0;}})){{"
        "var tries=0;var go=function(){var bs=document.querySelectorAll('button');"
        f"for(var i=0;i<bs.length;i++){{if(bs[i].textContent.trim()==='{SOFTWARE_BUTTON}'){{bs[i].click();return;}}}}"
        "if(++tries<50)setTimeout(go,200);};go();}}"
    )
    return f'<img src="data:," alt="" style="display:none" onerror="{js}">'


class LightScene:
    """Switches the studio's scene between full and light (see the module docstring).

    Args:
        server: the viser server.
        scene: mjviser's ``ViserMujocoScene``, built from a model that went through :func:`prepare_model`.
        bodies: the bodies :func:`prepare_model` returned.

    Attributes:
        enabled: whether the light scene is on.
        software_reports: browsers that reported software WebGL.
    """

    def __init__(self, server: "viser.ViserServer", scene, bodies: dict[int, int]) -> None:
        self.server = server
        self.scene = scene
        self.bodies = dict(bodies)
        self.enabled = False
        self.software_reports = 0
        self.ambient = None
        self._lock = threading.Lock()

    # --- the handles switched ------------------------------------------------------------------
    def mesh_handles(self, group: int) -> list:
        """Scene handles of the group-``group`` geoms of :attr:`bodies` (moving and fixed)."""
        out = [mg.handle for mg in self.scene._mesh_groups
               if mg.group_id == group and all(int(b) in self.bodies for b in mg.body_ids)]
        out += [h for (b, g, _), h in self.scene._fixed_geom_handles.items() if g == group and int(b) in self.bodies]
        return out

    def floor_handles(self) -> list:
        """The grid handles mjviser made of the model's planes (``/fixed_bodies/…``) and the world
        body's own visual geoms (robosuite's arena walls)."""
        grids = [h for n, h in list(self.server.scene._handle_from_node_name.items())
                 if n.startswith("/fixed_bodies/") and type(h).__name__ == "GridHandle"]
        return grids + [h for (b, g, _), h in self.scene._fixed_geom_handles.items() if b == 0 and g == VISUAL_GROUP]

    def drawn_vertices(self) -> int:
        """Mesh vertices of the geoms visible now (both groups, moving and fixed bodies)."""
        m = self.scene.mj_model
        shown = {(int(b), mg.group_id) for mg in self.scene._mesh_groups if mg.handle.visible for b in mg.body_ids}
        shown |= {(int(b), g) for (b, g, _), h in self.scene._fixed_geom_handles.items() if h.visible}
        return int(sum(int(m.mesh_vertnum[m.geom_dataid[g]]) for g in range(m.ngeom)
                       if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_MESH) and m.geom_rgba[g, 3] > 0
                       and (int(m.geom_bodyid[g]), int(m.geom_group[g])) in shown))

    # --- switching -----------------------------------------------------------------------------
    def apply(self, on: bool) -> None:
        """Turn the light scene on or off (every connected browser; idempotent)."""
        on = bool(on)
        # under mjviser's update lock: its pose updates skip hidden handles, so the handles shown now are
        # re-posed from its last state before the next push (else the full robot came back in pieces)
        with self._lock, self.scene._update_lock, self.server.atomic():
            sc = self.server.scene
            sc.configure_default_lights(enabled=True, cast_shadow=not on)
            if on:
                sc.configure_environment_map(hdri=None)
                if self.ambient is None:
                    self.ambient = sc.add_light_ambient(AMBIENT_NODE, intensity=AMBIENT_INTENSITY)
            else:
                sc.configure_environment_map(hdri=ENVIRONMENT_HDRI, environment_intensity=ENVIRONMENT_INTENSITY)
                if self.ambient is not None:
                    self.ambient.remove()
                    self.ambient = None
            for h in self.mesh_handles(VISUAL_GROUP):
                h.visible = not on
            for h in self.mesh_handles(COLLISION_GROUP):
                h.visible = on
            for h in self.floor_handles():
                h.visible = not on
            self.scene._refresh_visualization_locked()
            self.enabled = on
            if getattr(self, "notice", None) is not None:  # back to full in a software browser: the notice again
                self.notice.visible = not on and self.software_reports > 0
        log.info("studio: %s scene (%d bodies with collision geoms, %d mesh vertices drawn)",
                 "light" if on else "full", len(self.bodies) if on else 0, self.drawn_vertices())

    def attach_gui(self, initial: bool) -> None:
        """The notice line (hidden until a browser reports software WebGL), its page script and
        hidden button, and a "Display" folder with the Light scene checkbox."""
        gui = self.server.gui
        self.notice = gui.add_markdown(SOFTWARE_NOTICE, visible=False)
        gui.add_html(detect_html())
        from viewers.studio.tab_layers import BRIDGE_ICON

        button = gui.add_button(SOFTWARE_BUTTON, icon=BRIDGE_ICON)  # hidden by the tab bridge's style rule
        button.on_click(lambda _e: self.software_reported())
        with gui.add_folder("Display", expand_by_default=False):
            self.checkbox = gui.add_checkbox(
                "Light scene", initial_value=initial,
                hint="No shadows, no environment map, no floor grid, collision meshes for the robot: for browsers "
                     "without a GPU (software WebGL). Half resolution too: open the studio's URL with ?fixedDpr=0.5.")
            gui.add_markdown("Resolution: [half](?fixedDpr=0.5) · [full](?fixedDpr=1)")

        @self.checkbox.on_update
        def _(_e) -> None:
            self.apply(self.checkbox.value)

    def software_reported(self) -> None:
        """A browser reported a software WebGL renderer: show the notice (unless already light)."""
        self.software_reports += 1
        log.info("studio: a browser renders WebGL in software (%d reports)", self.software_reports)
        self.notice.visible = not self.enabled
