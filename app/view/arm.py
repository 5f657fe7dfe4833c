"""The *Arm* tab: the PyBullet cell (:class:`orepack.sim.SimSession`) mirrored in the Viser
scene, playing the *Pack* tab's setup. It talks to the pack view only through
:class:`ArmHost` (its session, camera aim and notifications)."""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from orepack.errors import OrepackError

if TYPE_CHECKING:
    from ..lab import Lab
    from ..sessions import Session

__all__ = ["ArmPanel", "ArmHost", "ARM_OFFSET"]

log = logging.getLogger("orepack.lab")


class ArmHost(Protocol):
    """What the arm panel needs of the view it sits in."""

    session: Session | None
    closed: threading.Event

    def aim_camera(
        self, position: tuple[float, float, float], look_at: tuple[float, float, float]
    ) -> None: ...

    def notify(self, title: str, body: str) -> None: ...


ARM_OFFSET = (0.0, 2.6, 0.0)  # the simulated cell sits behind the bin view in the scene


class ArmPanel:
    """The PyBullet cell (:class:`orepack.sim.SimSession`) mirrored in the scene from
    ``link_poses()``, with the hand-eye camera images beside it. It plays the *Pack* tab's
    setup (library, instance, mode, policy, seed). Shows why when the simulator is unavailable.
    """

    def __init__(self, lab: Lab, client: Any, tab: Any, host: ArmHost):
        self.lab = lab
        self.client = client
        self.host = host
        self.sim: Any = None
        self.lock = threading.Lock()
        self.playing = threading.Event()
        self.reason = (
            lab.simulator_status()
            if lab.settings.simulator
            else "the simulator is switched off (OREPACK_LAB_SIMULATOR=false)"
        )
        gui = client.gui
        self._nodes: dict[str, Any] = {}
        with tab:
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
        self.host.aim_camera((ox - 0.35, oy - 0.95, oz + 0.95), (ox + 0.4, oy, oz + 0.1))

    def start(self) -> None:
        from orepack import sim

        s = self.host.session
        if s is None:
            return
        self.pause()
        self.close()
        self.g_start.disabled = True
        self.g_info.content = "Building the cell…"
        try:
            with self.lock:
                pol = self.lab.catalog.make(
                    s.policy_name, s.library, s.mode, s.bin, s.search, s.instance
                )
                self.sim = sim.SimSession()
                self.sim.reset(s.library, s.instance, pol, s.seed, bin=s.bin, mode=s.mode)
                self._mirror()
        except OrepackError as e:
            self.host.notify("The arm cannot start", str(e))
            self.close()
            self.g_info.content = f"Could not start: {e}"
            return
        finally:
            self.g_start.disabled = False
        self.g_step.disabled = self.g_play.disabled = self.g_view.disabled = False
        self.g_info.content = (
            f"Episode ready: {s.library.name}"
            f"{', ' + s.instance if s.instance else ''}, {s.mode}, "
            f"policy {s.policy_name}, seed {s.seed}."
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
                self.host.notify("Arm step failed", str(e))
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
            while self.playing.is_set() and not self.host.closed.is_set():
                if not self.step():
                    break
            self.playing.clear()
            if not self.host.closed.is_set():
                self.g_play.label, self.g_play.icon = "Run arm", "player-play"

        threading.Thread(target=run, daemon=True, name="orepack-viser-arm").start()

    def pause(self) -> None:
        self.playing.clear()

    def _mirror(self) -> None:
        """Create, move or remove the mirrored parts (under ``/arm``)."""
        sc = self.client.scene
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
            if top is not None and not self.host.closed.is_set():
                top.remove()  # removes the mirrored parts with it
            self._nodes.clear()
