"""What the Replay tab shows beside the replayed scene: plots, clouds, trail and a low-pass preview.

:class:`ReplayExtras` lives inside the Replay tab (built by :class:`~viewers.panels.replay.ReplayPanel`)
and is told when a dataset opens, an episode loads and a frame is shown (all on the sim worker):

- an episode list (length and source per episode), a playback speed and a play/pause hotkey (space);
- per-camera point-cloud toggles drawing the frame's stored ``point_cloud_<camera>``;
- the end-effector trail (``agent_pos[:, :3]`` up to the frame);
- the action plot (target position x, y, z) with a cursor series marking the current frame;
- the episode's DCT spectrum with its ATV and JerkRMS;
- a low-pass preview: ``L_f`` of the episode's actions, over the whole episode or per 16-step
  chunk, drawn in the scene beside the raw target path and in both plots, with the JerkRMS of
  the target path before and after filtering.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fgo_studio.config import is_point_cloud_key
from fgo_studio.metrics import APPROACH_STEPS, CONTROL_DT, atv, jerk_rms
from viewers.widgets.live_plot import LivePlot
from viewers.widgets.status import md_escape

WHOLE = "whole episode"
PER_CHUNK = "per 16-step chunk"
CHUNK = 16
RAW_COLOR = (30, 120, 220)
FILTERED_COLOR = (230, 90, 20)
TRAIL_COLOR = (40, 170, 60)
CLOUD_COLORS = ((40, 110, 220), (220, 60, 160), (60, 180, 120), (200, 160, 30))


def lowpass_preview(actions: np.ndarray, f: int, mode: str = WHOLE, chunk: int = CHUNK) -> np.ndarray:
    """``L_f`` of an episode's actions ``(T, D)``: over all ``T`` steps, or per ``chunk`` steps.

    ``f = 0`` returns the actions unchanged (no preview). Per chunk, a last chunk shorter than
    ``chunk`` keeps ``min(f, its length)`` coefficients.
    """
    from fgo_studio.frequency import low_pass

    a = np.asarray(actions, dtype=np.float64)
    if f <= 0:
        return a.copy()
    if mode == WHOLE:
        return low_pass(a, min(int(f), len(a)))
    out = np.empty_like(a)
    for s in range(0, len(a), chunk):
        part = a[s : s + chunk]
        out[s : s + chunk] = low_pass(part, min(int(f), len(part)))
    return out


def path_jerk_rms(positions: np.ndarray, dt: float = CONTROL_DT) -> float:
    """JerkRMS [m/s³] of a position path ``(T, 3)`` over the whole episode (nan below 4 steps)."""
    return jerk_rms(np.asarray(positions, dtype=np.float64), dt=dt, window=None)


def spectrum_energy(x: np.ndarray) -> np.ndarray:
    """DCT energy per coefficient ``(T,)``: the squared coefficients summed over dimensions."""
    from fgo_studio.frequency import dct

    return (np.asarray(dct(np.asarray(x, dtype=np.float64))) ** 2).sum(axis=1)


def segments(points: np.ndarray) -> np.ndarray:
    """``(T, 3)`` points → ``(max(T-1, 1), 2, 3)`` float32 segments (one degenerate for T < 2)."""
    p = np.asarray(points, dtype=np.float32)
    if len(p) < 2:
        p = np.concatenate([p, p])[:2] if len(p) else np.zeros((2, 3), np.float32)
    return np.stack([p[:-1], p[1:]], axis=1)


class ReplayExtras:
    """Plots, point clouds, trail and the low-pass preview of the Replay tab (see the module docstring)."""

    def __init__(self, panel: Any) -> None:
        self.panel = panel
        self.server = panel.server
        gui = self.server.gui
        self.actions: np.ndarray | None = None
        self.filtered: np.ndarray | None = None
        self.eef: np.ndarray | None = None
        self.clouds: dict[str, np.ndarray] = {}
        self.cloud_boxes: dict[str, Any] = {}
        self.nodes: dict[str, Any] = {}
        self.metrics: dict[str, float] = {}
        self._acc = 0.0
        self.episode_list = gui.add_dropdown("Episode list", options=("(open a dataset)",), initial_value="(open a dataset)",
                                             disabled=True)
        self.speed = gui.add_slider("Speed", min=0.25, max=4.0, step=0.25, initial_value=1.0, hint="Playback speed (× control rate).")
        self.hotkey = gui.add_command("Replay: play / pause", description="Replay tab: play or pause", hotkey="space")
        self.cloud_folder = gui.add_folder("Point clouds")
        with self.cloud_folder:
            self.no_clouds = gui.add_markdown("The dataset has no point clouds.")
        self.trail_box = gui.add_checkbox("End-effector trail", initial_value=True)
        with gui.add_folder("Low-pass preview"):
            self.lp_f = gui.add_slider("Cutoff f", min=0, max=CHUNK, step=1, initial_value=0, hint="L_f keeps the first f DCT coefficients (0 = off).")
            self.lp_mode = gui.add_dropdown("Over", options=(WHOLE, PER_CHUNK), initial_value=PER_CHUNK)
            self.metrics_md = gui.add_markdown("")
        self.action_plot = LivePlot(gui, "action target position", "frame",
                                    ["x", "y", "z", "x L_f", "y L_f", "z L_f", "frame"], min_interval_s=0.15, height=170,
                                    colors=("#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#bcbd22", "#d62728", "#444444"))
        self.spectrum_plot = LivePlot(gui, "DCT energy of the actions (log10)", "coefficient", ["raw", "L_f"],
                                      min_interval_s=0.15, height=150, colors=("#1f77b4", "#ff7f0e"))

        @self.episode_list.on_update
        def _(event) -> None:
            if event.client is not None and panel.store is not None:
                panel.stop()
                panel.submit(panel.load_episode, int(str(self.episode_list.value).split(" ")[0]))

        @self.hotkey.on_trigger
        def _(_) -> None:
            if panel.playing:
                panel.stop()
            else:
                panel.play()

        def redraw(event) -> None:
            if event.client is not None and self.actions is not None:
                panel.submit(self._apply_filter)

        self.lp_f.on_update(redraw)
        self.lp_mode.on_update(redraw)
        self.trail_box.on_update(lambda e: e.client is not None and panel.submit(self.on_frame, panel.frame))

    # --- hooks (sim worker) -------------------------------------------------------------------------
    def on_open(self, store: Any) -> None:
        """A dataset opened: fill the episode list and the per-camera toggles."""
        lengths = store.episode_lengths
        source = store.attrs.get("source", "?")
        ok = store.attrs.get("episode_success")
        labels = tuple(f"{i} · {int(n)} steps · {source}" + ("" if ok is None else (" · success" if ok[i] else " · fail"))
                       for i, n in enumerate(lengths))
        with self.server.atomic():
            self.episode_list.options = labels or ("(no episodes)",)
            self.episode_list.value = labels[0] if labels else "(no episodes)"
            self.episode_list.disabled = not labels
        partial = set(store.partial_keys()) if hasattr(store, "partial_keys") else set()
        keys = sorted(k for k in store.keys() if is_point_cloud_key(k) and k not in partial)
        gui = self.server.gui
        with self.cloud_folder:
            for k in keys:
                if k not in self.cloud_boxes:
                    box = gui.add_checkbox(k, initial_value=True)
                    box.on_update(lambda e: e.client is not None and self.panel.submit(self.on_frame, self.panel.frame))
                    self.cloud_boxes[k] = box
        for k, box in self.cloud_boxes.items():
            box.visible = k in keys
        self.no_clouds.visible = not keys

    def on_episode(self, store: Any, i: int, sl: slice) -> None:
        """Episode ``i`` loaded: read its actions, eef path and clouds; draw the plots and paths."""
        keys = store.keys()
        self.actions = np.asarray(store.read("action", sl.start, sl.stop), dtype=np.float64) if "action" in keys else None
        self.eef = (np.asarray(store.read("agent_pos", sl.start, sl.stop), dtype=np.float64)[:, :3]
                    if "agent_pos" in keys else None)
        joints = np.asarray(store.read("joint_pos", sl.start, sl.stop), dtype=np.float64) if "joint_pos" in keys else None
        self.clouds = {k: np.asarray(store.read(k, sl.start, sl.stop), dtype=np.float32)
                       for k, box in self.cloud_boxes.items() if box.visible}
        label = next((o for o in self.episode_list.options if o.startswith(f"{i} ")), None)
        if label is not None and self.episode_list.value != label:
            self.episode_list.value = label
        self.metrics = {}
        if self.actions is not None and len(self.actions) >= 2:
            self.metrics["atv"] = atv(self.actions, window=APPROACH_STEPS)
        if joints is not None:
            self.metrics["jerk_rms"] = jerk_rms(joints, dt=CONTROL_DT)
        if self.actions is not None:
            self.nodes["raw"] = self.server.scene.add_line_segments("/replay/action_path", segments(self.actions[:, :3]),
                                                                    RAW_COLOR, thickness=0.002)
        self._apply_filter(send_frame=False)

    def _apply_filter(self, send_frame: bool = True) -> None:
        if self.actions is None:
            return
        f, mode = int(self.lp_f.value), str(self.lp_mode.value)
        self.filtered = lowpass_preview(self.actions, f, mode)
        pos, fpos = self.actions[:, :3], self.filtered[:, :3]
        self.metrics["path_jerk_raw"] = path_jerk_rms(pos)
        self.metrics["path_jerk_filtered"] = path_jerk_rms(fpos)
        node = self.server.scene.add_line_segments("/replay/action_path_lowpass", segments(fpos), FILTERED_COLOR, thickness=0.002)
        node.visible = f > 0
        self.nodes["filtered"] = node
        e_raw = np.log10(spectrum_energy(pos) + 1e-12)
        e_f = np.log10(spectrum_energy(fpos) + 1e-12)
        self.spectrum_plot.set_data(np.arange(len(pos), dtype=np.float64), e_raw, e_f)
        m = self.metrics
        txt = [f"ATV {m['atv']:.4f} units/step" if "atv" in m else "",
               f"JerkRMS {m['jerk_rms']:.2f} rad/s³ (joints, first {APPROACH_STEPS} steps)" if "jerk_rms" in m else "",
               f"target-path JerkRMS {m['path_jerk_raw']:.2f} m/s³"
               + (f" → **{m['path_jerk_filtered']:.2f}** with L_{f} ({md_escape(mode)})" if f > 0 else "")]
        self.metrics_md.content = "  \n".join(t for t in txt if t)
        self._send_actions(self.panel.frame)
        if send_frame:
            self.on_frame(self.panel.frame)

    def _send_actions(self, k: int) -> None:
        if self.actions is None:
            return
        a, fa = self.actions[:, :3], self.filtered[:, :3]
        lo, hi = float(min(a.min(), fa.min())), float(max(a.max(), fa.max()))
        cursor = np.full(len(a), lo)
        cursor[int(np.clip(k, 0, len(a) - 1))] = hi  # a spike from the bottom to the top at the frame
        self.action_plot.set_data(np.arange(len(a), dtype=np.float64), a[:, 0], a[:, 1], a[:, 2],
                                  fa[:, 0], fa[:, 1], fa[:, 2], cursor)

    def on_frame(self, k: int) -> None:
        """Frame ``k`` shown: cursor, trail and the frame's point clouds."""
        self._send_actions(k)
        scene = self.server.scene
        if self.eef is not None and self.trail_box.value:
            self.nodes["trail"] = scene.add_line_segments("/replay/eef_trail", segments(self.eef[: k + 1]), TRAIL_COLOR, thickness=0.004)
        elif "trail" in self.nodes:
            self.nodes.pop("trail").remove()
        for j, (key, cloud) in enumerate(self.clouds.items()):
            name = f"/replay/clouds/{key}"
            if self.cloud_boxes[key].value and k < len(cloud):
                color = np.asarray(CLOUD_COLORS[j % len(CLOUD_COLORS)], np.uint8)
                self.nodes[name] = scene.add_point_cloud(name, points=cloud[k], colors=np.broadcast_to(color, cloud[k].shape).copy(),
                                                         point_size=0.006)
            elif name in self.nodes:
                self.nodes.pop(name).remove()

    def frames_to_advance(self) -> int:
        """Frames the next playback tick moves (speed × 1 tick, carrying the fraction)."""
        self._acc += float(self.speed.value)
        n = int(self._acc)
        self._acc -= n
        return n

    def close(self) -> None:
        self.action_plot.close()
        self.spectrum_plot.close()
