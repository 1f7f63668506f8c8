"""viewers package of FGO Studio (see docs/design.md): the browser studio.

``viewers.studio.command`` is the ``fgo-studio studio`` command; ``viewers.studio.app.StudioApp`` owns the viser
server, the task's MuJoCo scene (mjviser) and the panels in ``viewers.panels``; ``viewers.studio.workers``
is the one thread that touches the simulator. viewers may import fgo_studio, trainers and
recorders; nothing imports viewers.
"""
