"""``TabLayers``: every studio tab owns one layer of the 3-D scene, shown only while the tab is open.

A panel draws under ``/<title lower-case>/…`` (Replay's clouds and trails under ``/replay``,
Inspect's chunk paths under ``/inspect``, Evaluate's rollout paths under ``/evaluate``, Record's
gizmo and live clouds under ``/record``). Each of these roots is an axis-less frame node, created
before the panels build; entering a tab sets its frame ``visible`` and hides every other tab's.
The browser hides the children of a hidden node (three.js propagates visibility down the tree)
and the children's own ``visible`` flags are never touched, so a tab's drawings come back as
they were. The robot and the objects (``/bodies/…``) belong to no tab.

**How the server learns the open tab.** viser 1.1 sends nothing when a tab is clicked: the tab
group's selection is React state in the browser (``PlainTabGroup``), and ``GuiTabGroupHandle``
has no callback. The studio therefore adds a bridge: one button per tab labelled
``tab:<title>`` after the tab group, hidden by a style rule, and a page script that, on every
click of a ``[role=tab]`` element, clicks the hidden button of that tab. The script is the
``onerror`` of an image in an :meth:`add_html` element (viser renders HTML with
``innerHTML``, which runs no ``<script>``). The button's ``on_click`` is an ordinary viser
event, so the layer switches on the server and every connected browser shows the same layer
(the scene is shared); a page that connects opens on the first tab, so its layer is shown then.

**Clear.** Every tab with a layer gets a "Clear drawings" button at the bottom: it hides the
layer's point clouds and line segments (not Record's gizmo or target frame) until the panel
draws them again (Replay's next frame, Inspect's next step, Evaluate's next rollout).
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING, Iterable

if TYPE_CHECKING:
    import viser

    from viewers.panels.base import Panel

log = logging.getLogger(__name__)

__all__ = ["BRIDGE_PREFIX", "TabLayers", "bridge_html", "layer_root"]

BRIDGE_PREFIX = "tab:"
"""Label prefix of the hidden buttons that report a tab click to the server."""

BRIDGE_ICON = "ghost-2"
"""The tabler icon of the bridge buttons: the style rule hides buttons that hold it."""

DRAWING_TABS = frozenset({"Record", "Replay", "Inspect", "Evaluate"})
"""Tabs that draw in the scene and get a Clear button (a panel may say so itself: ``draws = True``)."""


def layer_root(title: str) -> str:
    """Scene node name of the layer of the tab titled ``title`` (``"Replay"`` → ``"/replay"``)."""
    return "/" + title.strip().lower().replace(" ", "_")


def bridge_html() -> str:
    """The HTML of the tab bridge: a style that hides the bridge buttons and a one-shot script
    (an image's ``onerror``) adding a capture-phase click listener on the tabs."""
    js = (
        "if(!window.__fgoTabBridge){window.__fgoTabBridge=1;"
        "document.addEventListener('click',function(e){"
        "var t=e.target.closest&&e.target.closest('[role=tab]');if(!t)return;"
        "var name='" + BRIDGE_PREFIX + "'+t.textContent.trim();"
        "var bs=document.querySelectorAll('button');"
        "for(var i=0;i<bs.length;i++){if(bs[i].textContent.trim()===name){bs[i].click();return;}}"
        "},true);}"
    )
    style = (f"<style>button:has(svg.icon-tabler-{BRIDGE_ICON}){{display:none !important}}"
             f"div:has(> button svg.icon-tabler-{BRIDGE_ICON}){{display:none !important}}</style>")
    # "data:," is no image: the browser fires onerror once, when the element is mounted
    return f'{style}<img src="data:," alt="" style="display:none" onerror="{js}">'


class TabLayers:
    """The tabs' scene layers, the tab bridge and the Clear buttons.

    Build it in two steps: the constructor makes the layer frames (before the panels add nodes
    under them), :meth:`attach` adds the bridge and the Clear buttons once the panels are built.

    Args:
        server: the viser server.
        titles: the tab titles, in tab order; the first is the open tab at start.

    Attributes:
        frames: ``{title: frame handle}`` of each layer root.
        active: title of the tab whose layer is shown.
        switches: number of tab changes seen (tests wait on it).
    """

    DRAWING_TYPES = ("PointCloudHandle", "LineSegmentsHandle", "SplineCatmullRomHandle", "SplineCubicBezierHandle")
    """Scene handle classes that "Clear drawings" hides (gizmos and frames stay)."""

    def __init__(self, server: "viser.ViserServer", titles: Iterable[str]) -> None:
        self.server = server
        self.titles = list(titles)
        self._lock = threading.Lock()
        self.frames = {t: server.scene.add_frame(layer_root(t), show_axes=False, visible=(i == 0))
                       for i, t in enumerate(self.titles)}
        self.active = self.titles[0] if self.titles else ""
        self.switches = 0
        self.clear_buttons: dict[str, object] = {}

    def attach(self, panels: "list[Panel]") -> None:
        """Add the hidden bridge buttons (after the tab group) and a Clear button in each tab."""
        gui = self.server.gui
        gui.add_html(bridge_html())
        for t in self.titles:
            b = gui.add_button(BRIDGE_PREFIX + t, icon=BRIDGE_ICON)
            b.on_click(lambda _e, t=t: self.show(t))
        for p in panels:
            if p.title not in self.frames or not getattr(p, "draws", p.title in DRAWING_TABS):
                continue
            with p.tab:
                b = gui.add_button("Clear drawings", color="gray", hint=f"Hide this tab's paths and point clouds (under {layer_root(p.title)}) "
                                                           "until it draws them again.")
            b.on_click(lambda _e, t=p.title: self.clear(t))
            self.clear_buttons[p.title] = b
        if self.titles:  # a page opens on the first tab: show its layer (the scene is shared by all pages)
            self.server.on_client_connect(lambda _client: self.show(self.titles[0]))

    def show(self, title: str) -> None:
        """Show the layer of tab ``title`` and hide every other tab's (unknown titles are ignored)."""
        if title not in self.frames:
            log.debug("tab layers: no layer for tab %r", title)
            return
        with self._lock, self.server.atomic():
            for t, f in self.frames.items():
                want = t == title
                if f.visible != want:
                    f.visible = want
            self.active = title
            self.switches += 1

    def nodes(self, title: str) -> dict[str, object]:
        """``{node name: handle}`` of every scene node inside tab ``title``'s layer."""
        root = layer_root(title) + "/"
        return {n: h for n, h in list(self.server.scene._handle_from_node_name.items()) if n.startswith(root)}

    def clear(self, title: str) -> int:
        """Hide the drawings (point clouds, line segments) of tab ``title``; return how many."""
        n = 0
        with self.server.atomic():
            for h in self.nodes(title).values():
                if type(h).__name__ in self.DRAWING_TYPES and h.visible:
                    h.visible = False
                    n += 1
        log.info("tab layers: cleared %d drawings of %s", n, title)
        return n

    def shown(self, title: str) -> bool:
        """Whether tab ``title``'s layer is shown."""
        return bool(self.frames[title].visible)
