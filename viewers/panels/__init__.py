"""Studio panels: one file per tab, listed in :data:`PANELS` in tab order.

A panel class takes a :class:`~viewers.studio.context.StudioContext` and the tab group to add its tab
to (see :class:`~viewers.panels.base.Panel`). A new tab is one new file here plus one line in
:data:`PANELS`; the app builds, starts and closes the panels by looping over the list.
"""

from viewers.panels.base import Panel, PlayingPanel
from viewers.panels.evaluate import EvaluatePanel
from viewers.panels.inspect import InspectPanel
from viewers.panels.record import RecordPanel
from viewers.panels.replay import ReplayPanel
from viewers.panels.simulation import SimulationPanel
from viewers.panels.train import TrainPanel

PANELS: list[type[Panel]] = [
    SimulationPanel,
    RecordPanel,
    ReplayPanel,
    InspectPanel,
    TrainPanel,
    EvaluatePanel,
]
"""Panel classes in tab order."""

__all__ = ["PANELS", "EvaluatePanel", "InspectPanel", "Panel", "PlayingPanel", "RecordPanel", "ReplayPanel", "SimulationPanel", "TrainPanel"]
