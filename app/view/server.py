"""The lab's Viser server: one :class:`~app.view.pack.ClientView` per connected browser tab
(each with its own session, so tabs do not fight). Built and stopped in the FastAPI lifespan
(``app/main.py``)."""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING, Any

from ..errors import LabStartupError
from .pack import ClientView

if TYPE_CHECKING:
    from ..lab import Lab

__all__ = ["LabViser", "SOFTWARE_NOTICE", "close_software_notice"]

log = logging.getLogger("orepack.lab")

#: the id of the notice Viser's page shows by itself when the browser renders WebGL in
#: software (no GPU): it stays until closed, over the top left of the 3D view
SOFTWARE_NOTICE = "webgl-software-rendering"
#: seconds after a tab connects at which the notice is closed again: the page raises it when
#: its first component mounts, which on a busy machine can come after the connection's first
#: messages (closing a notice that is not shown does nothing)
NOTICE_RECLOSE_S = (1.0, 3.0, 8.0)


def close_software_notice(client: Any) -> bool:
    """Close Viser's software-rendering notice in ``client``'s page (the Help tab says so).

    Viser has no public call for a notice its page raised itself; the message that closes a
    notification by id is sent on the tab's connection. False (logged) where this Viser
    lacks it: the notice then stays, nothing else changes."""
    try:
        from viser._messages import RemoveNotificationMessage

        client._websock_connection.queue_message(RemoveNotificationMessage(SOFTWARE_NOTICE))
    except (ImportError, AttributeError, TypeError):
        log.debug("cannot close Viser's software-rendering notice", exc_info=True)
        return False
    return True


class LabViser:
    """The Viser server of the lab and one :class:`ClientView` per connected tab.

    Args:
        lab: the running lab (catalog, settings).
    """

    def __init__(self, lab: Lab):
        self.lab = lab
        self.server: Any = None
        self.port: int | None = None
        self.views: dict[int, ClientView] = {}
        self._lock = threading.Lock()

    def start(self, host: str, port: int) -> None:
        """Start Viser on ``host:port``.

        Raises:
            LabStartupError: the port is taken (Viser would have moved to another one).
        """
        import viser

        server = viser.ViserServer(host=host, port=port, label="orepack lab", verbose=False)
        got = server.get_port()
        if port != 0 and got != port:
            server.stop()
            raise LabStartupError(
                f"Viser port {port} on {host} is already in use (Viser moved to {got}); "
                f"choose another with --viser-port"
            )
        try:  # Host, Origin and token checks on every websocket (app.middleware)
            from ..middleware import access_of, guard_viser

            guard_viser(server, access_of(self.lab))
        except RuntimeError as e:
            server.stop()
            raise LabStartupError(str(e)) from None
        self.server, self.port = server, got
        server.gui.configure_theme(
            control_width="large", show_share_button=False, brand_color=(13, 148, 136)
        )
        # docked, not floating: the 3D canvas then ends where the panel begins
        server.gui.main_panel.dock_right()
        server.scene.set_up_direction("+z")
        # a library1 bin (20 x 40 mm) seen from its bottom wall; each tab re-aims on its bin
        server.initial_camera.position = (0.4, -0.36, 0.76)
        server.initial_camera.look_at = (0.4, 0.38, 0.0)
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def stop(self) -> None:
        with self._lock:
            views = list(self.views.values())
            self.views.clear()
        for v in views:
            v.close()
        if self.server is not None:
            self.server.stop()
            self.server = None

    def _connect(self, client: Any) -> None:
        close_software_notice(client)
        for t in NOTICE_RECLOSE_S:
            timer = threading.Timer(t, self._reclose, args=(client.client_id, client))
            timer.daemon = True
            timer.start()
        with self._lock:
            full = len(self.views) >= self.lab.settings.viser_max_clients
        if full:
            client.gui.add_markdown(
                f"**The lab view is full** ({self.lab.settings.viser_max_clients} tabs have "
                "their own session). Close another tab and reload this one."
            )
            return
        try:
            view = ClientView(self.lab, client)
        except Exception:
            log.exception("viser view failed to build")
            client.gui.add_markdown("**The lab view failed to start**; see the server log.")
            return
        with self._lock:
            self.views[client.client_id] = view

    def _reclose(self, client_id: int, client: Any) -> None:
        if self.server is not None and client_id in self.server.get_clients():
            close_software_notice(client)

    def _disconnect(self, client: Any) -> None:
        with self._lock:
            view = self.views.pop(client.client_id, None)
        if view is not None:
            view.close()
