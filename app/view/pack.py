"""The *Pack* tab of one Viser browser tab: a live 3D bin, the policy's decision per step (NFM
per rotation, mask, probabilities, value, heuristic scores), a PD chart, controls and a cell
inspector; the 3D bin is drawn by :class:`app.view.scene.BinScene`.

Callbacks are thin: read the widget, call one :class:`~app.lab.Lab` or
:class:`~app.sessions.Session` method (which calls the library), redraw.

Why this file is long: one Viser tab's widgets, their callbacks and redraws share the tab's
handles and state (:class:`ClientView`); each callback stays a few lines.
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
from .scene import BinScene, cell_size

if TYPE_CHECKING:
    from ..lab import Lab
    from ..sessions import Session

__all__ = ["ClientView", "ALL_ORES"]

log = logging.getLogger("orepack.lab")

ALL_ORES = "(all ores)"
#: the agent's search: the lab's default (top 4 where the decision fits its budget), 0, 4
SEARCH_OF = {"auto": None, "off": 0, "top 4": 4}
SEARCH_CHOICES = tuple(SEARCH_OF)


class ClientView:
    """The view of one browser tab: its session, its scene and its panel."""

    def __init__(self, lab: Lab, client: Any):
        self.lab = lab
        self.client = client
        self.lock = threading.RLock()
        self.playing = threading.Event()
        self.closed = threading.Event()
        self.session: Session | None = None
        self._room: Any = None  # the budget held for the session (Lab.view_session)
        self.selected: tuple[int, int] | None = None
        self._play_thread: threading.Thread | None = None
        self.scene = BinScene(client)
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
                self.g_search = gui.add_dropdown(
                    "Agent search",
                    SEARCH_CHOICES,
                    initial_value=SEARCH_CHOICES[0],
                    hint="the agent only: decision-time rollout search over its top N "
                    "candidates (docs/agent.md); auto: the lab's default, top 4 wherever the "
                    "decision fits its budget",
                    disabled=self.g_policy.value != "agent",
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
        for h in (self.g_instance, self.g_policy, self.g_search):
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
        agent = self.g_policy.value == "agent"
        self.g_search.disabled = not agent  # the search is the agent's own
        search = SEARCH_OF[self.g_search.value] if agent else 0
        try:
            # charged and held against the lab's budget like a REST session (app/costs.py)
            setup = self.lab.plan(
                self.g_library.value,
                None if inst == ALL_ORES else inst,
                self.g_bin.value.strip() or None,
                self.g_mode.value,
                self.g_policy.value,
                search,
            )
            s, room = self.lab.view_session(
                f"viser:{self.client.client_id}", setup, int(self.g_seed.value)
            )
        except OrepackError as e:
            self.notify("Cannot start this setup", str(e))
            return
        with self.lock:
            self._release_room()
            self.session, self._room = s, room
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
        with self.lock:
            self._release_room()

    def _release_room(self) -> None:
        """Give the budget back the room of the session this tab lets go of."""
        room, self._room = self._room, None
        if room is not None:
            self.lab.sessions.release(room)

    # ------------------------------------------------------------------ scene
    @property
    def cell(self) -> float:
        """Cell size in scene units (metres: the library's unit length)."""
        assert self.session is not None
        return cell_size(self.session)

    def aim_camera(
        self, position: tuple[float, float, float], look_at: tuple[float, float, float]
    ) -> None:
        self.scene.aim_camera(position, look_at)

    def _draw_bin_frame(self) -> None:
        assert self.session is not None
        self.scene.draw_frame(self.session, self._on_floor_click)

    def _redraw(self, full: bool) -> None:
        """Redraw scene and panel from the session (``full``: also every placed ore)."""
        assert self.session is not None
        with self.client.atomic():
            self.scene.redraw(self.session, full)
            self._redraw_panel()

    def _redraw_panel(self) -> None:
        s = self.session
        assert s is not None
        info, d = s.info, s.pending
        L, W = s.bin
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
                f"**{s.label}** places **{info['ore']}** in rotation **k={k}** "
                f"({90 * k}°) at column **y={y}**, landing row **x={x}** (action a={d.action})."
            ]
            if d.probabilities is not None:
                lines.append(f"probability of this action: {float(d.probabilities[d.action]):.3f}")
            if d.value is not None:
                lines.append(f"critic value V(s) = {float(d.value):.3f}")
            if d.scores is not None and np.isfinite(d.scores[d.action]):
                lines.append(f"heuristic score of this action: {float(d.scores[d.action]):.4g}")
            q = d.extra.get("search_q")
            if q:  # the searched candidates' mean playout PD, best first
                best = sorted(q.items(), key=lambda t: -t[1])
                lines.append(
                    "search (mean playout PD): "
                    + ", ".join(f"a={a}: {100 * v:.1f} %" for a, v in best)
                )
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
        L, W = s.bin
        y = int(np.floor(p[0] / self.cell))
        x = L - 1 - int(np.floor(p[1] / self.cell))
        if 0 <= x < L and 0 <= y < W:
            with self.lock:
                self.selected = (x, y)
                self._show_cell(x, y)

    def _show_cell(self, x: int, y: int) -> None:
        s = self.session
        assert s is not None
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
        self.scene.mark_cell(s, x, y, occ)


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
- Without GPU acceleration the browser draws this view in software (slower: lower
  *Steps / s* if *Play* stutters); Viser's notice saying so is closed at once, so that it
  does not cover the bin.
"""
