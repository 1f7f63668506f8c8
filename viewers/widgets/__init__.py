"""Widgets that several studio panels share: a status line, a rate-limited live plot and a path
picker over the workspace's datasets and checkpoints."""

from viewers.widgets.live_plot import LivePlot
from viewers.widgets.path_picker import PathPicker, find_checkpoints, find_datasets
from viewers.widgets.status import StatusLine

__all__ = ["LivePlot", "PathPicker", "StatusLine", "find_checkpoints", "find_datasets"]
