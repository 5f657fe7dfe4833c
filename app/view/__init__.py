"""The lab's Viser view: :class:`LabViser` (the server, one view per browser tab), the *Pack*
view (:mod:`app.view.pack`), the *Arm* panel (:mod:`app.view.arm`) and the scene meshes
(:mod:`app.view.meshes`). Importing this package imports ``viser``; the lab does so only when
the view is switched on."""

from .meshes import extrude_cells, outline_segments
from .pack import ClientView
from .server import LabViser

__all__ = ["LabViser", "ClientView", "extrude_cells", "outline_segments"]
