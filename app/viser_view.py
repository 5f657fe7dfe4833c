"""The Viser view: a live 3D bin, the policy's decision per step (NFM per rotation, mask,
probabilities, value, heuristic scores), a PD chart, controls, a cell inspector and the arm
panel. Each browser tab gets its own session (its own env and policy), so tabs do not fight.

Scene coordinates: cell ``(x, y)`` of the bin matrix (x = row, 0 at the top, L-1 the bottom
wall) is the square ``[y, y+1] x [L-1-x, L-x]`` times the cell size on the floor (z = 0): the
bin reads like its matrix printed on paper, bottom wall nearest the default camera.

Callbacks are thin: read the widget, call one :class:`~app.sessions.Session` method (which
calls the library), redraw.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from orepack.errors import OrepackError
from orepack.nfm import landing_np
from orepack.ores import parse_bin, unique_rotations

from .images import action_strip, nfm_montage
from .lab import Lab, LabStartupError
from .sessions import Session

__all__ = ["LabViser", "ClientView", "extrude_cells"]

log = logging.getLogger("orepack.lab")

# Ore colours by pool index; no yellows: yellow is kept for the chosen and the last placement.
PALETTE = [
    (66, 133, 244),
    (234, 67, 53),
    (52, 168, 83),
    (171, 71, 188),
    (0, 172, 193),
    (255, 112, 67),
    (92, 107, 192),
    (240, 98, 146),
    (38, 166, 154),
    (141, 110, 99),
    (120, 144, 156),
    (124, 179, 66),
    (41, 182, 246),
    (236, 64, 122),
    (126, 87, 194),
    (0, 137, 123),
    (198, 40, 40),
    (21, 101, 192),
    (46, 125, 50),
    (106, 27, 154),
]
ALL_ORES = "(all ores)"
HEIGHT = 0.6  # ore height in cells


def extrude_cells(
    cells: np.ndarray,
    L: int,
    c: float,
    h: float,
    z0: float = 0.0,
    origin: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """A closed-looking mesh of cells ``(n, 2)`` (x, y) raised by ``h``: a top face per cell
    and a side face wherever the neighbour is not in the set (so an ore reads as one piece).

    Returns:
        ``(vertices (V, 3) float32, faces (F, 3) uint32)``.
    """
    cells = np.asarray(cells, int).reshape(-1, 2)
    S = {(int(x), int(y)) for x, y in cells}
    ox, oy = origin
    quads = []
    z1 = z0 + h
    for x, y in S:
        X0, X1 = ox + y * c, ox + (y + 1) * c
        Y0, Y1 = oy + (L - 1 - x) * c, oy + (L - x) * c
        quads.append(((X0, Y0, z1), (X1, Y0, z1), (X1, Y1, z1), (X0, Y1, z1)))
        if (x + 1, y) not in S:
            quads.append(((X0, Y0, z0), (X1, Y0, z0), (X1, Y0, z1), (X0, Y0, z1)))
        if (x - 1, y) not in S:
            quads.append(((X1, Y1, z0), (X0, Y1, z0), (X0, Y1, z1), (X1, Y1, z1)))
        if (x, y - 1) not in S:
            quads.append(((X0, Y1, z0), (X0, Y0, z0), (X0, Y0, z1), (X0, Y1, z1)))
        if (x, y + 1) not in S:
            quads.append(((X1, Y0, z0), (X1, Y1, z0), (X1, Y1, z1), (X1, Y0, z1)))
    V = np.asarray(quads, np.float32).reshape(-1, 3)
    q = np.arange(len(quads), dtype=np.uint32)[:, None] * 4
    F = np.concatenate([q + np.array([0, 1, 2], np.uint32), q + np.array([0, 2, 3], np.uint32)])
    return V, F


def outline_segments(cells: np.ndarray, L: int, c: float, z: float) -> np.ndarray:
    """The outline of a set of cells at height ``z``: ``(N, 2, 3)`` segments along every cell
    side whose neighbour is not in the set (the shape's border, holes included)."""
    S = {(int(x), int(y)) for x, y in np.asarray(cells, int).reshape(-1, 2)}
    segs = []
    for x, y in S:
        X0, X1 = y * c, (y + 1) * c
        Y0, Y1 = (L - 1 - x) * c, (L - x) * c
        if (x + 1, y) not in S:
            segs.append(((X0, Y0, z), (X1, Y0, z)))
        if (x - 1, y) not in S:
            segs.append(((X0, Y1, z), (X1, Y1, z)))
        if (x, y - 1) not in S:
            segs.append(((X0, Y0, z), (X0, Y1, z)))
        if (x, y + 1) not in S:
            segs.append(((X1, Y0, z), (X1, Y1, z)))
    return np.asarray(segs, np.float32).reshape(-1, 2, 3)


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
            from .middleware import access_of, guard_viser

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

    def _disconnect(self, client: Any) -> None:
        with self._lock:
            view = self.views.pop(client.client_id, None)
        if view is not None:
            view.close()


class ClientView:
    """The view of one browser tab: its session, its scene and its panel."""

    def __init__(self, lab: Lab, client: Any):
        self.lab = lab
        self.client = client
        self.lock = threading.RLock()
        self.playing = threading.Event()
        self.closed = threading.Event()
        self.session: Session | None = None
        self.selected: tuple[int, int] | None = None
        self._ore_nodes: list[Any] = []
        self._play_thread: threading.Thread | None = None
        # A new tab applies the server's initial camera and reports it, which would undo an
        # aim sent before that first report: so the first report triggers the aim.
        self._camera_reported = False
        self._aim: tuple | None = None

        def first_report(_cam: Any) -> None:
            if not self._camera_reported:
                self._camera_reported = True
                if self._aim is not None:
                    self._aim_camera(*self._aim)

        client.camera.on_update(first_report)
        self._build_gui()
        self.arm = ArmPanel(self)
        self.new_session()

    # ------------------------------------------------------------------ panel
    def _build_gui(self) -> None:
        gui = self.client.gui
        cat = self.lab.catalog
        tabs = gui.add_tab_group()
        pack = tabs.add_tab("Pack", icon="box")
        with pack:
            with gui.add_folder("Setup"):
                libs = cat.library_names()
                self.g_library = gui.add_dropdown("Library", libs, initial_value="library1")
                self.g_instance = gui.add_dropdown(
                    "Instance", self._instance_options("library1"), initial_value="S-5-1"
                )
                self.g_bin = gui.add_text("Bin (LxW)", "", hint="empty: the instance's bin")
                self.g_mode = gui.add_dropdown("Mode", ("op1s", "op2s"), initial_value="op1s")
                self.g_policy = gui.add_dropdown(
                    "Policy",
                    self._policy_options("op1s"),
                    initial_value=self.lab.default_policy("op1s"),
                )
                self.g_rescan = gui.add_button(
                    "Rescan checkpoints and user library",
                    icon="folder-search",
                    hint=f"offer the *.json checkpoints in {self.lab.settings.checkpoints_dir} "
                    "and the ores saved on the Draw page since this tab opened",
                )
                self.g_seed = gui.add_number("Seed", 0, min=0, max=2**31 - 1, step=1)
                self.g_new = gui.add_button(
                    "New episode", icon="refresh", hint="apply the setup and start again"
                )
            with gui.add_folder("Run"):
                self.g_step = gui.add_button("Step", icon="player-track-next", color="teal")
                self.g_play = gui.add_button("Play", icon="player-play")
                self.g_speed = gui.add_slider("Steps / s", 1, 30, 1, 4)
                self.g_reset = gui.add_button("Reset (same seed)", icon="rotate")
                self.g_stats = gui.add_markdown("")
            with gui.add_folder("Decision"):
                self.g_decision = gui.add_markdown("")
                self.g_nfm = gui.add_image(
                    np.full((8, 8, 3), 255, np.uint8),
                    label="No-fit matrix per rotation (teal = fits)",
                    format="png",
                )
                self.g_actions = gui.add_image(
                    np.full((4, 8, 3), 255, np.uint8),
                    label="Actions a = kW + y (rows k, grey = masked)",
                    format="png",
                )
                self.g_probs = gui.add_uplot(
                    (np.zeros(2), np.zeros(2)),
                    ({"label": "a"}, {"label": "p"}),
                    scales={"x": {"time": False}},
                    title="Policy output over the 4W actions",
                    aspect=2.0,
                )
            with gui.add_folder("Packing density"):
                self.g_pd = gui.add_uplot(
                    (np.zeros(1), np.zeros(1)),
                    (
                        {"label": "step"},
                        {
                            "label": "PD",
                            "stroke": "#0d9488",
                            "width": 2,
                            "fill": "rgba(13,148,136,0.12)",
                        },
                    ),
                    scales={"x": {"time": False}, "y": {"auto": False, "range": (0.0, 1.0)}},
                    title="PD over steps",
                    aspect=2.0,
                )
            with gui.add_folder("Cell inspector"):
                self.g_cell = gui.add_markdown("Click a cell of the bin to see its NFM values.")
        self.arm_tab = tabs.add_tab("Arm", icon="robot")
        help_tab = tabs.add_tab("Help", icon="help")
        with help_tab:
            gui.add_markdown(_HELP)

        self.g_library.on_update(lambda _: self._on_library())
        for h in (self.g_instance, self.g_policy):
            h.on_update(lambda _: self.new_session())
        self.g_mode.on_update(lambda _: self._on_mode())
        self.g_new.on_click(lambda _: self.new_session())
        self.g_rescan.on_click(lambda _: self._rescan())
        self.g_reset.on_click(lambda _: self.reset())
        self.g_step.on_click(lambda _: self.step())
        self.g_play.on_click(lambda _: self.toggle_play())

    def _instance_options(self, library: str) -> tuple[str, ...]:
        return (ALL_ORES, *[i.id for i in self.lab.catalog.instances_of(library)])

    def _policy_options(self, mode: str) -> tuple[str, ...]:
        cat = self.lab.catalog
        names = [n for n, p in cat.policies.items() if p.available and mode in p.modes]
        return tuple(names + cat.checkpoint_files())

    def _on_library(self) -> None:
        opts = self._instance_options(self.g_library.value)
        self.g_instance.options = opts
        self.g_instance.value = opts[1] if len(opts) > 1 else opts[0]
        self.new_session()

    def _rescan(self) -> None:
        self.g_policy.options = self._policy_options(self.g_mode.value)
        self.g_library.options = tuple(self.lab.catalog.library_names())
        n = len(self.lab.catalog.checkpoint_files())
        lib = self.lab.user_library.library()
        self.client.add_notification(
            "Rescanned",
            f"{n} checkpoint file(s) in {self.lab.settings.checkpoints_dir}; "
            f"{len(lib.ores) if lib else 0} ore(s) in the user library",
            auto_close_seconds=4.0,
        )

    def _on_mode(self) -> None:
        mode = self.g_mode.value
        opts = self._policy_options(mode)
        self.g_policy.options = opts
        if self.g_policy.value not in opts:
            self.g_policy.value = self.lab.default_policy(mode)
        self.new_session()

    def _notify(self, title: str, body: str) -> None:
        self.client.add_notification(title, body, color="red", auto_close_seconds=8.0)

    # ------------------------------------------------------------------ actions
    def new_session(self) -> None:
        """Build a session from the setup widgets (thin: the lab builds it)."""
        self.pause()
        inst = self.g_instance.value
        try:
            bin_text = self.g_bin.value.strip()
            if bin_text:
                parse_bin(bin_text)
            lib = self.lab.catalog.library(self.g_library.value)
            instance = self.lab.catalog.instance(
                self.g_library.value, None if inst == ALL_ORES else inst
            )
            L, W = (
                parse_bin(bin_text) if bin_text else instance.bin if instance else lib.default_bin
            )
            pol = self.lab.catalog.make(self.g_policy.value, lib, self.g_mode.value, (L, W))
            s = Session(
                lib,
                instance.id if instance else None,
                self.g_mode.value,
                pol,
                self.g_policy.value,
                int(self.g_seed.value),
                f"viser:{self.client.client_id}",
                bin=(L, W) if bin_text else None,
            )
        except OrepackError as e:
            self._notify("Cannot start this setup", str(e))
            return
        with self.lock:
            self.session = s
            self.selected = None
            self._draw_bin_frame()
            self._redraw(full=True)
        self.arm.on_session()

    def reset(self) -> None:
        self.pause()
        with self.lock:
            if self.session is None:
                return
            self.session.reset()
            self._redraw(full=True)

    def step(self) -> bool:
        """One policy step; False when the episode is over."""
        with self.lock:
            s = self.session
            if s is None or s.done:
                return False
            try:
                s.step()
            except OrepackError as e:
                self._notify("Step refused", str(e))
                return False
            self._redraw(full=False)
            return not s.done

    def toggle_play(self) -> None:
        if self.playing.is_set():
            self.pause()
        else:
            self.playing.set()
            self.g_play.label = "Pause"
            self.g_play.icon = "player-pause"
            self._play_thread = threading.Thread(
                target=self._play, daemon=True, name="orepack-viser-play"
            )
            self._play_thread.start()

    def pause(self) -> None:
        self.playing.clear()
        t = self._play_thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._play_thread = None
        if not self.closed.is_set():
            self.g_play.label = "Play"
            self.g_play.icon = "player-play"

    def _play(self) -> None:
        while self.playing.is_set() and not self.closed.is_set():
            t = time.perf_counter()
            if not self.step():
                self.playing.clear()
                break
            dt = 1.0 / max(1, int(self.g_speed.value)) - (time.perf_counter() - t)
            if dt > 0:
                self.closed.wait(dt)
        if not self.closed.is_set():
            self.g_play.label = "Play"
            self.g_play.icon = "player-play"

    def close(self) -> None:
        self.closed.set()
        self.playing.clear()
        self.arm.close()

    # ------------------------------------------------------------------ scene
    @property
    def cell(self) -> float:
        """Cell size in scene units (metres: the library's unit length)."""
        assert self.session is not None
        return self.session.library.unit_length_mm / 1000.0

    def _color(self, ore_id: str | None) -> tuple[int, int, int]:
        assert self.session is not None
        ids = [o.id for o in self.session.env.pool]
        return PALETTE[ids.index(ore_id) % len(PALETTE)] if ore_id in ids else (150, 150, 150)

    def _draw_bin_frame(self) -> None:
        """Floor, grid, walls, labels and camera for the session's bin size."""
        s = self.session
        assert s is not None
        sc = self.client.scene
        L, W = s.env.bin_size
        c = self.cell
        sc.reset()
        sc.set_up_direction("+z")
        # softer light than the default: ore tops keep their colour instead of washing out
        sc.configure_environment_map("warehouse", environment_intensity=0.15)
        sc.configure_default_lights(enabled=True, cast_shadow=True)
        floor_cells = np.argwhere(np.ones((L, W), bool))
        V, F = extrude_cells(floor_cells, L, c, 0.02 * c, z0=-0.02 * c)
        floor = sc.add_mesh_simple(
            "/bin/floor", V, F, color=(236, 239, 243), flat_shading=True, cast_shadow=False
        )
        floor.on_click(self._on_floor_click)
        sc.add_grid(
            "/bin/grid",
            width=W * c,
            height=L * c,
            cell_size=c,
            section_size=5 * c,
            position=(W * c / 2, L * c / 2, 0.001),
            cell_color=(205, 210, 218),
            section_color=(160, 168, 180),
            shadow_opacity=0.2,
        )
        t, hgt = 0.25 * c, 1.2 * c
        for name, dims, pos in (
            ("bottom", (W * c + 2 * t, t, hgt), (W * c / 2, -t / 2, hgt / 2 - 0.02 * c)),
            ("top", (W * c + 2 * t, t, hgt), (W * c / 2, L * c + t / 2, hgt / 2 - 0.02 * c)),
            ("left", (t, L * c, hgt), (-t / 2, L * c / 2, hgt / 2 - 0.02 * c)),
            ("right", (t, L * c, hgt), (W * c + t / 2, L * c / 2, hgt / 2 - 0.02 * c)),
        ):
            sc.add_box(
                f"/bin/wall_{name}",
                color=(120, 130, 145),
                dimensions=dims,
                position=pos,
                opacity=0.35 if name == "bottom" else 0.55,
                cast_shadow=False,
            )
        sc.add_label(
            "/bin/label_bottom", f"bottom wall (x = {L - 1})", position=(W * c / 2, -1.2 * c, 0.0)
        )
        sc.add_label("/bin/label_top", "x = 0", position=(W * c / 2, L * c + 1.2 * c, 0.0))
        side = max(L, W) * c
        self._aim_camera((W * c * 0.5, -0.45 * side, 0.95 * side), (W * c * 0.5, L * c * 0.47, 0.0))
        self._ore_nodes = []
        self._frame_key = (L, W, c)

    def _aim_camera(
        self, position: tuple[float, float, float], look_at: tuple[float, float, float]
    ) -> None:
        self._aim = (position, look_at)
        cam = self.client.camera
        if not self._camera_reported:
            return  # aimed on the tab's first camera report (see _build_gui)
        # position first: setting it shifts look_at along (viser keeps the orientation)
        cam.position = position
        cam.look_at = look_at

    def _draw_ore(
        self, name: str, m: np.ndarray | None, origin: tuple[float, float], color, label: str
    ) -> None:
        sc = self.client.scene
        if m is None:
            sc.remove_by_name(name)
            sc.remove_by_name(name + "_label")
            return
        cells = np.argwhere(np.asarray(m) > 0)
        h = m.shape[0]
        V, F = extrude_cells(cells, h, self.cell, HEIGHT * self.cell, origin=origin)
        sc.add_mesh_simple(name, V, F, color=color, flat_shading=True)
        sc.add_label(
            name + "_label",
            label,
            position=(
                origin[0] + m.shape[1] * self.cell / 2,
                origin[1] + h * self.cell + 0.6 * self.cell,
                0.0,
            ),
        )

    def _redraw(self, full: bool) -> None:
        """Redraw scene and panel from the session (``full``: also every placed ore)."""
        s = self.session
        assert s is not None
        sc = self.client.scene
        L, W = s.env.bin_size
        c = self.cell
        info = s.info
        with self.client.atomic():
            if full:
                for n in self._ore_nodes:
                    n.remove()
                self._ore_nodes = []
                todo = s.placements
            else:
                todo = s.placements[len(self._ore_nodes) :]
            if todo and self._ore_nodes:
                # the previous "last" ore goes back to its own colour
                self._ore_nodes[-1].color = self._color(
                    s.placements[len(self._ore_nodes) - 1]["ore"]
                )
            for i, p in enumerate(todo):
                V, F = extrude_cells(np.array(p["cells"]), L, c, HEIGHT * c)
                last = i == len(todo) - 1
                color = self._color(p["ore"])
                self._ore_nodes.append(
                    sc.add_mesh_simple(
                        f"/bin/ores/{len(self._ore_nodes)}",
                        V,
                        F,
                        color=_brighten(color) if last else color,
                        flat_shading=True,
                    )
                )
            if s.placements:
                seg = outline_segments(
                    np.array(s.placements[-1]["cells"]), L, c, HEIGHT * c + 0.002
                )
                sc.add_line_segments("/bin/last", seg, (255, 196, 0), thickness=0.12 * c)
            else:
                sc.remove_by_name("/bin/last")
            # the pending decision, as a ghost where the ore will land
            ghost = s.pending_cells()
            if ghost is not None and len(ghost):
                V, F = extrude_cells(ghost, L, c, HEIGHT * c, z0=0.002)
                sc.add_mesh_simple(
                    "/bin/ghost",
                    V,
                    F,
                    color=(255, 214, 0),
                    opacity=0.45,
                    flat_shading=True,
                    cast_shadow=False,
                    side="double",
                )
                sc.add_line_segments(
                    "/bin/ghost_outline",
                    outline_segments(np.asarray(ghost), L, c, HEIGHT * c + 0.004),
                    (234, 88, 12),
                    thickness=0.08 * c,
                )
            else:
                sc.remove_by_name("/bin/ghost")
                sc.remove_by_name("/bin/ghost_outline")
            # current and next ore beside the bin
            # left of the bin: the panel covers the right side of the canvas
            m = info["ore_matrix"]
            wide = max(
                (mm.shape[1] for mm in (m, info["next_ore_matrix"]) if mm is not None), default=1
            )
            left = -(wide + 2.5) * c
            self._draw_ore(
                "/side/current",
                m,
                (left, L * c * 0.6),
                self._color(info["ore"]),
                f"current: {info['ore']}",
            )
            nxt = info["next_ore_matrix"] if s.mode == "op2s" else None
            self._draw_ore(
                "/side/next",
                nxt,
                (left, L * c * 0.2),
                self._color(info["next_ore"]),
                f"next: {info['next_ore']}",
            )
            self._redraw_panel()

    def _redraw_panel(self) -> None:
        s = self.session
        assert s is not None
        info, d = s.info, s.pending
        L, W = s.env.bin_size
        st = s.state(nfm=False)
        status = "**episode over**" if s.done else ("playing" if self.playing.is_set() else "ready")
        self.g_stats.content = (
            f"| | |\n|---|---|\n| status | {status} |\n| step | {s.steps} |\n"
            f"| PD | **{100 * st['pd']:.1f} %** |\n| placed | {st['placed']} |\n"
            f"| set aside (misfits) | {st['misfits']} |\n| dangerous actions | {st['dangerous']} |\n"
            f"| bin | {L} x {W} ({s.library.name}{', ' + s.instance if s.instance else ''}) |\n"
            f"| current / next ore | {info['ore']} / {info['next_ore'] if s.mode == 'op2s' else '—'} |"
        )
        ore = info["ore_matrix"]
        chosen = None
        shapes = None
        if ore is not None:
            shapes = [np.rot90(ore, k).shape for k in range(4)]
        if d is not None and ore is not None:
            k, y = divmod(int(d.action), W)
            x = int(landing_np(s.obs["nfm"][k])[y])
            chosen = (k, x, y)
            lines = [
                f"**{s.policy_name}** places **{info['ore']}** in rotation **k={k}** "
                f"({90 * k}°) at column **y={y}**, landing row **x={x}** (action a={d.action})."
            ]
            if d.probabilities is not None:
                lines.append(f"probability of this action: {float(d.probabilities[d.action]):.3f}")
            if d.value is not None:
                lines.append(f"critic value V(s) = {float(d.value):.3f}")
            if d.scores is not None and np.isfinite(d.scores[d.action]):
                lines.append(f"heuristic score of this action: {float(d.scores[d.action]):.4g}")
            if s.decision_ms is not None:
                lines.append(f"decided in {s.decision_ms:.1f} ms")
            self.g_decision.content = "  \n".join(lines)
        else:
            self.g_decision.content = (
                "The episode is over." if s.done else "No decision (no ore to place)."
            )
        uniq = unique_rotations(ore) if ore is not None else None
        self.g_nfm.image = nfm_montage(s.obs["nfm"], uniq, chosen, shapes)
        weights = None
        if d is not None:
            weights = d.probabilities if d.probabilities is not None else d.scores
        self.g_actions.image = action_strip(
            info["action_mask"], weights, d.action if d is not None else None, W
        )
        a = np.arange(4 * W, dtype=np.float64)
        if d is not None and d.probabilities is not None:
            ys, lab = np.asarray(d.probabilities, np.float64), "probability"
        elif d is not None and d.scores is not None:
            sc = np.asarray(d.scores, np.float64)
            fin = np.isfinite(sc)
            lo, hi = (sc[fin].min(), sc[fin].max()) if fin.any() else (0.0, 1.0)
            ys = np.where(fin, (sc - lo) / (hi - lo) if hi > lo else 1.0, np.nan)
            lab = "score (normalised, masked = gap)"
        else:
            ys, lab = np.zeros(4 * W), "none"
        self.g_probs.data = (a, ys)
        self.g_probs.scales = {"x": {"time": False, "auto": False, "range": (0.0, 4.0 * W - 1)}}
        self.g_probs.series = (
            {"label": "action a"},
            {"label": lab, "stroke": "#2563eb", "width": 1.5, "points": {"show": True, "size": 4}},
        )
        hist = np.asarray(s.pd_history, np.float64)
        self.g_pd.data = (np.arange(len(hist), dtype=np.float64), hist)
        if self.selected is not None:
            self._show_cell(*self.selected)

    # ------------------------------------------------------------------ cell inspector
    def _on_floor_click(self, event: Any) -> None:
        s = self.session
        if s is None:
            return
        o, dvec = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
        if abs(dvec[2]) < 1e-9:
            return
        p = o - o[2] / dvec[2] * dvec
        L, W = s.env.bin_size
        y = int(np.floor(p[0] / self.cell))
        x = L - 1 - int(np.floor(p[1] / self.cell))
        if 0 <= x < L and 0 <= y < W:
            with self.lock:
                self.selected = (x, y)
                self._show_cell(x, y)

    def _show_cell(self, x: int, y: int) -> None:
        s = self.session
        assert s is not None
        L, W = s.env.bin_size
        c = self.cell
        nfm = s.obs["nfm"][:, x, y]
        occ = bool(s.obs["bin"][x, y] > 0.5)
        rows = "\n".join(
            f"| k={k} ({90 * k}°) | {nfm[k]:.3f} | {'fits' if nfm[k] <= 1e-6 else 'overlaps'} |"
            for k in range(4)
        )
        self.g_cell.content = (
            f"Cell **x={x}, y={y}** is {'occupied' if occ else 'free'}. NFM of the current ore "
            f"({s.info['ore']}) with its reference corner here:\n\n| rotation | NFM | |\n"
            f"|---|---|---|\n{rows}"
        )
        z = (HEIGHT * c if occ else 0.0) + 0.003
        self.client.scene.add_line_segments(
            "/bin/selected",
            outline_segments(np.array([[x, y]]), L, c, z),
            (37, 99, 235),
            thickness=0.1 * c,
        )


def _brighten(rgb: tuple[int, int, int], f: float = 0.35) -> tuple[int, int, int]:
    return tuple(int(v + (255 - v) * f) for v in rgb)  # type: ignore[return-value]


_HELP = """**orepack lab — Viser view**

- *Setup*: pick a library, an instance (or all ores), a bin size, OP-1s/OP-2s, a policy (the
  embedded models, every heuristic, or a checkpoint file from the lab's `checkpoints/` folder)
  and a seed; **New episode** applies it.
- *Run*: **Step** plays the decision shown under *Decision* (its placement is the yellow
  ghost in the bin); **Play** steps on its own at the chosen speed.
- *Decision*: the no-fit matrix of each rotation (teal cells: the ore fits with its upper-left
  corner there; the yellow box is the chosen placement), the action strip (4 rotations x W
  columns; grey = masked) and the policy's probabilities (learned policies) or scores
  (heuristics) over the 4W actions.
- Click a cell of the bin floor to read its NFM values.
- The last placed ore is outlined in yellow. Each tab has its own session.
"""


ARM_OFFSET = (0.0, 2.6, 0.0)  # the simulated cell sits behind the bin view in the scene


class ArmPanel:
    """The PyBullet cell (:class:`orepack.sim.SimSession`) mirrored in the scene from
    ``link_poses()``, with the hand-eye camera images beside it. It plays the *Pack* tab's
    setup (library, instance, mode, policy, seed). Shows why when the simulator is unavailable.
    """

    def __init__(self, view: ClientView):
        self.view = view
        self.sim: Any = None
        self.lock = threading.Lock()
        self.playing = threading.Event()
        self.reason = (
            view.lab.simulator_status()
            if view.lab.settings.simulator
            else "the simulator is switched off (OREPACK_LAB_SIMULATOR=false)"
        )
        gui = view.client.gui
        self._nodes: dict[str, Any] = {}
        with view.arm_tab:
            if self.reason is not None:
                self.g_status = gui.add_markdown(
                    f"**Simulator unavailable.** {self.reason}.\n\nThe packing view (tab "
                    "*Pack*) works without it."
                )
                return
            self.g_status = gui.add_markdown(
                "The Panda arm packs the *Pack* tab's setup in PyBullet: it looks at the ore "
                "with its hand-eye camera, perceives the ore and the bin, lets the policy "
                "decide and places the ore. The cell is mirrored behind the bin in the scene."
            )
            self.g_start = gui.add_button("Start arm episode", icon="robot", color="teal")
            self.g_step = gui.add_button(
                "Arm step (one ore)", icon="player-track-next", disabled=True
            )
            self.g_play = gui.add_button("Run arm", icon="player-play", disabled=True)
            self.g_view = gui.add_button("Look at the arm", icon="eye", disabled=True)
            self.g_info = gui.add_markdown("")
            self.g_ore = gui.add_image(
                np.full((8, 8, 3), 255, np.uint8),
                label="hand-eye camera: ore on the pad",
                format="jpeg",
                visible=False,
            )
            self.g_bin = gui.add_image(
                np.full((8, 8, 3), 255, np.uint8),
                label="hand-eye camera: bin after placing",
                format="jpeg",
                visible=False,
            )
        self.g_start.on_click(lambda _: self.start())
        self.g_step.on_click(lambda _: self.step())
        self.g_play.on_click(lambda _: self.toggle_play())
        self.g_view.on_click(lambda _: self.look())

    @property
    def available(self) -> bool:
        return self.reason is None

    def on_session(self) -> None:
        """The Pack setup changed: the arm episode no longer matches it."""
        if self.available and self.sim is not None:
            self.close()
            self.g_step.disabled = self.g_play.disabled = True
            self.g_info.content = "Setup changed: start a new arm episode."

    def look(self) -> None:
        ox, oy, oz = ARM_OFFSET
        self.view._aim_camera((ox - 0.35, oy - 0.95, oz + 0.95), (ox + 0.4, oy, oz + 0.1))

    def start(self) -> None:
        from orepack import sim

        v = self.view
        s = v.session
        if s is None:
            return
        self.pause()
        self.close()
        self.g_start.disabled = True
        self.g_info.content = "Building the cell…"
        try:
            with self.lock:
                pol = v.lab.catalog.make(v.g_policy.value, s.library, s.mode, s.env.bin_size)
                self.sim = sim.SimSession()
                self.sim.reset(s.library, s.instance, pol, s.seed, bin=s.env.bin_size, mode=s.mode)
                self._mirror()
        except OrepackError as e:
            v._notify("The arm cannot start", str(e))
            self.close()
            self.g_info.content = f"Could not start: {e}"
            return
        finally:
            self.g_start.disabled = False
        self.g_step.disabled = self.g_play.disabled = self.g_view.disabled = False
        self.g_info.content = (
            f"Episode ready: {s.library.name}"
            f"{', ' + s.instance if s.instance else ''}, {s.mode}, "
            f"policy {v.g_policy.value}, seed {s.seed}."
        )
        self.look()

    def step(self) -> bool:
        """One pick-perceive-decide-place; False when the arm episode is over."""
        with self.lock:
            if self.sim is None or self.sim.done:
                return False
            self.g_step.disabled = True
            try:
                st = self.sim.step()
            except OrepackError as e:
                self.view._notify("Arm step failed", str(e))
                return False
            finally:
                self.g_step.disabled = False
            self._mirror()
            self._show(st)
            return not self.sim.done

    def _show(self, st: Any) -> None:
        imgs = st.images
        if "ore" in imgs:
            self.g_ore.image = np.ascontiguousarray(np.asarray(imgs["ore"])[..., :3], np.uint8)
            self.g_ore.visible = True
        if "bin" in imgs:
            self.g_bin.image = np.ascontiguousarray(np.asarray(imgs["bin"])[..., :3], np.uint8)
            self.g_bin.visible = True
        ph = st.phase_s
        fail = f"**{st.failure}**" if st.failure else "none"
        self.g_info.content = (
            f"| | |\n|---|---|\n| step | {st.index + 1} ({st.ore_id}) |\n"
            f"| action | k={st.rotation}, y={st.column}, x={st.row} |\n"
            f"| placement error | {st.placement_error_cells:.2f} cells |\n| failure | {fail} |\n"
            f"| perceived bin accuracy | {100 * st.bin_accuracy:.1f} % |\n"
            f"| PD (referee) | {100 * st.pd:.1f} % |\n"
            f"| time | {st.step_s:.2f} s (perceive {ph['perceive']:.2f}, decide "
            f"{ph['decide']:.3f}, move {ph['move']:.2f}) |\n"
            f"| status | {'episode over' if st.done else 'running'} |"
        )

    def toggle_play(self) -> None:
        if self.playing.is_set():
            self.pause()
            return
        self.playing.set()
        self.g_play.label, self.g_play.icon = "Pause arm", "player-pause"

        def run() -> None:
            while self.playing.is_set() and not self.view.closed.is_set():
                if not self.step():
                    break
            self.playing.clear()
            if not self.view.closed.is_set():
                self.g_play.label, self.g_play.icon = "Run arm", "player-play"

        threading.Thread(target=run, daemon=True, name="orepack-viser-arm").start()

    def pause(self) -> None:
        self.playing.clear()

    def _mirror(self) -> None:
        """Create, move or remove the mirrored parts (under ``/arm``)."""
        sc = self.view.client.scene
        if "/arm" not in self._nodes:
            self._nodes["/arm"] = sc.add_frame("/arm", position=ARM_OFFSET, show_axes=False)
            # the cell's own 3 m floor would hide the bin view; a light grid stands in for it
            self._nodes["/arm/grid"] = sc.add_grid(
                "/arm/grid",
                width=1.6,
                height=1.6,
                cell_size=0.1,
                section_size=0.5,
                position=(0.3, 0.0, 0.0),
            )
        seen = {"/arm", "/arm/grid"}
        for part in self.sim.link_poses(geometry=True):
            if part["name"] == "floor":
                continue
            name = "/arm/" + "".join(
                ch if ch.isalnum() or ch in "_-/" else "_" for ch in str(part["name"])
            )
            seen.add(name)
            pos = tuple(float(v) for v in part["position"])
            wxyz = tuple(float(v) for v in part["quaternion_wxyz"])
            node = self._nodes.get(name)
            if node is not None:
                node.position, node.wxyz = pos, wxyz
                continue
            self._nodes[name] = self._add_part(sc, name, part, pos, wxyz)
        for name in [n for n in self._nodes if n not in seen]:
            self._nodes.pop(name).remove()

    @staticmethod
    def _add_part(sc: Any, name: str, part: dict, pos, wxyz) -> Any:
        rgba = part.get("rgba") or (0.7, 0.7, 0.7, 1.0)
        color = tuple(int(255 * float(v)) for v in rgba[:3])
        opacity = float(rgba[3]) if len(rgba) > 3 and float(rgba[3]) < 1.0 else None
        kind = part.get("kind")
        dims = [float(v) for v in part.get("dimensions", (0.02, 0.02, 0.02))]
        if kind == "mesh" and "vertices" in part:
            V = np.asarray(part["vertices"], np.float32) * np.asarray(
                part.get("scale", (1, 1, 1)), np.float32
            )
            return sc.add_mesh_simple(
                name,
                V,
                np.asarray(part["faces"], np.uint32),
                color=color,
                opacity=opacity,
                position=pos,
                wxyz=wxyz,
                flat_shading=False,
            )
        if kind == "marker":
            return sc.add_box(
                name,
                color=(30, 30, 30),
                dimensions=(dims[0], dims[0], 0.001),
                position=pos,
                wxyz=wxyz,
            )
        if kind == "sphere":
            return sc.add_icosphere(name, radius=dims[0], color=color, position=pos, wxyz=wxyz)
        if kind in ("cylinder", "capsule"):
            return sc.add_cylinder(
                name, radius=dims[1], height=dims[0], color=color, position=pos, wxyz=wxyz
            )
        box = dims if len(dims) == 3 else (dims[0],) * 3
        return sc.add_box(
            name, color=color, dimensions=tuple(box), opacity=opacity, position=pos, wxyz=wxyz
        )

    def close(self) -> None:
        self.pause()
        with self.lock:
            if self.sim is not None:
                try:
                    self.sim.close()
                except Exception:
                    log.exception("closing the simulator failed")
                self.sim = None
            top = self._nodes.get("/arm")
            if top is not None and not self.view.closed.is_set():
                top.remove()  # removes the mirrored parts with it
            self._nodes.clear()
