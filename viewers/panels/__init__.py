"""Studio panels: small classes, each building its widgets inside its own tab.

A panel takes the :class:`~viewers.app.StudioApp` and the tab group to add its tab to. Its
callbacks never touch the simulator themselves; they hand the work to ``app.worker``.
"""

from viewers.panels.base import Panel
from viewers.panels.replay import ReplayPanel
from viewers.panels.scene import SimulationPanel

__all__ = ["Panel", "ReplayPanel", "SimulationPanel"]
