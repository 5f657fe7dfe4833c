"""The *Pack* tab of one Viser browser tab: a live 3D bin, the policy's decision per step (NFM
per rotation, mask, probabilities, value, heuristic scores), a PD chart, controls and a cell
inspector. Scene coordinates are those of :mod:`app.view.meshes`.

Callbacks are thin: read the widget, call one :class:`~app.lab.Lab` or
:class:`~app.sessions.Session` method (which calls the library), redraw.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from orepack.errors import OrepackError
from orepack.nfm import canonical_rotations

from ..images import action_strip, nfm_montage
from .arm import ArmPanel
from .meshes import HEIGHT, PALETTE, brighten, extrude_cells, outline_segments

if TYPE_CHECKING:
    from ..lab import Lab
    from ..sessions import Session

__all__ = ["ClientView", "ALL_ORES"]

log = logging.getLogger("orepack.lab")

ALL_ORES = "(all ores)"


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
                    self.aim_camera(*self._aim)

        client.camera.on_update(first_report)
        self._build_gui()
        self.arm = ArmPanel(lab, client, self.arm_tab, self)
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

    def notify(self, title: str, body: str) -> None:
        self.client.add_notification(title, body, color="red", auto_close_seconds=8.0)

    # ------------------------------------------------------------------ actions
    def new_session(self) -> None:
        """Build a session from the setup widgets (thin: the lab builds it)."""
        self.pause()
        inst = self.g_instance.value
        try:
            s = self.lab.build_session(
                f"viser:{self.client.client_id}",
                self.g_library.value,
                None if inst == ALL_ORES else inst,
                self.g_bin.value.strip() or None,
                self.g_mode.value,
                self.g_policy.value,
                int(self.g_seed.value),
            )
        except OrepackError as e:
            self.notify("Cannot start this setup", str(e))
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
                self.notify("Step refused", str(e))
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
            with self.lock:
                if self.session is not None:
                    self._redraw_panel()  # the status no longer says "playing"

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
        self.aim_camera((W * c * 0.5, -0.45 * side, 0.95 * side), (W * c * 0.5, L * c * 0.47, 0.0))
        self._ore_nodes = []
        self._frame_key = (L, W, c)

    def aim_camera(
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
                        color=brighten(color) if last else color,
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
        p = d.placement if d is not None else None
        if d is not None and p is not None:
            k, y, x = p.rotation, p.column, p.row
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
        canon = canonical_rotations(ore) if ore is not None else None
        self.g_nfm.image = nfm_montage(s.obs["nfm"], canon, chosen, shapes)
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
