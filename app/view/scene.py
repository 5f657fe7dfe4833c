"""The 3D bin of one Viser tab: floor, walls and grid, the placed ores, the pending
decision's ghost, the current and next ore beside the bin, and the camera.

Scene coordinates are those of :mod:`app.view.meshes`: cell ``(x, y)`` is the square
``[y, y+1] x [L-1-x, L-x]`` times the cell size (the library's unit length, in metres).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .meshes import HEIGHT, PALETTE, brighten, extrude_cells, outline_segments

if TYPE_CHECKING:
    from ..sessions import Session

__all__ = ["BinScene", "cell_size", "backdrop", "FLOOR_RGB", "BACKDROP_RGB"]

# The bin's colours against the page: a pale floor with a slate grid inside dark walls, on a
# slate backdrop, so the first frame reads before any ore is placed (Viser's white
# background and a near-white floor made the empty bin white on white).
FLOOR_RGB = (226, 232, 240)
GRID_RGB, SECTION_RGB = (148, 163, 184), (100, 116, 139)
WALL_RGB = (51, 65, 85)
BACKDROP_RGB = ((100, 116, 139), (51, 65, 85))  # top and bottom of the backdrop's gradient
GHOST_RGB, GHOST_EDGE_RGB = (250, 204, 21), (194, 65, 12)


def backdrop(h: int = 64) -> np.ndarray:
    """The scene's backdrop: an ``h x 2`` RGB image, a vertical gradient between
    :data:`BACKDROP_RGB` (Viser stretches it over the canvas)."""
    t = np.linspace(0.0, 1.0, h)[:, None, None]
    top, bottom = (np.asarray(c, np.float64) for c in BACKDROP_RGB)
    img = top * (1 - t) + bottom * t
    return np.repeat(img, 2, axis=1).round().astype(np.uint8)


def cell_size(s: Session) -> float:
    """Cell size of a session's bin in scene units (metres: the library's unit length)."""
    return s.library.unit_length_mm / 1000.0


def _color(s: Session, ore_id: str | None) -> tuple[int, int, int]:
    ids = s.pool_ids
    return PALETTE[ids.index(ore_id) % len(PALETTE)] if ore_id in ids else (150, 150, 150)


class BinScene:
    """What one tab's scene shows of its session (see the module docstring)."""

    def __init__(self, client: Any):
        self.client = client
        self.ore_nodes: list[Any] = []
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

    def draw_frame(self, s: Session, on_floor_click: Callable[[Any], None]) -> None:
        """Floor, grid, walls, labels and camera for the session's bin size (the scene is
        cleared first); a click on the floor calls ``on_floor_click(event)``."""
        sc = self.client.scene
        L, W = s.bin
        c = cell_size(s)
        self.ore_nodes = []
        sc.reset()  # clears the backdrop too
        sc.set_background_image(backdrop(), format="png")
        sc.set_up_direction("+z")
        # softer light than the default: ore tops keep their colour instead of washing out
        sc.configure_environment_map("warehouse", environment_intensity=0.15)
        sc.configure_default_lights(enabled=True, cast_shadow=True)
        floor_cells = np.argwhere(np.ones((L, W), bool))
        V, F = extrude_cells(floor_cells, L, c, 0.02 * c, z0=-0.02 * c)
        floor = sc.add_mesh_simple(
            "/bin/floor", V, F, color=FLOOR_RGB, flat_shading=True, cast_shadow=False
        )
        floor.on_click(on_floor_click)
        sc.add_grid(
            "/bin/grid",
            width=W * c,
            height=L * c,
            cell_size=c,
            section_size=5 * c,
            position=(W * c / 2, L * c / 2, 0.001),
            cell_color=GRID_RGB,
            section_color=SECTION_RGB,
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
                color=WALL_RGB,
                dimensions=dims,
                position=pos,
                # the near wall lighter: the ores behind it stay in sight
                opacity=0.5 if name == "bottom" else 0.85,
                cast_shadow=False,
            )
        sc.add_label(
            "/bin/label_bottom", f"bottom wall (x = {L - 1})", position=(W * c / 2, -1.2 * c, 0.0)
        )
        sc.add_label("/bin/label_top", "x = 0", position=(W * c / 2, L * c + 1.2 * c, 0.0))
        side = max(L, W) * c
        self.aim_camera((W * c * 0.5, -0.45 * side, 0.95 * side), (W * c * 0.5, L * c * 0.47, 0.0))

    def aim_camera(
        self, position: tuple[float, float, float], look_at: tuple[float, float, float]
    ) -> None:
        """Point the tab's camera (deferred until the tab's first camera report)."""
        self._aim = (position, look_at)
        cam = self.client.camera
        if not self._camera_reported:
            return  # aimed on the tab's first camera report (see __init__)
        # position first: setting it shifts look_at along (viser keeps the orientation)
        cam.position = position
        cam.look_at = look_at

    def _draw_ore(
        self,
        name: str,
        m: np.ndarray | None,
        origin: tuple[float, float],
        color: tuple[int, int, int],
        label: str,
        c: float,
    ) -> None:
        sc = self.client.scene
        if m is None:
            sc.remove_by_name(name)
            sc.remove_by_name(name + "_label")
            return
        cells = np.argwhere(np.asarray(m) > 0)
        h = m.shape[0]
        V, F = extrude_cells(cells, h, c, HEIGHT * c, origin=origin)
        sc.add_mesh_simple(name, V, F, color=color, flat_shading=True)
        sc.add_label(
            name + "_label",
            label,
            position=(
                origin[0] + m.shape[1] * c / 2,
                origin[1] + h * c + 0.6 * c,
                0.0,
            ),
        )

    def redraw(self, s: Session, full: bool) -> None:
        """Placed ores, the last one's outline, the pending decision's ghost and the current
        and next ore beside the bin (``full``: every placed ore again, else only the new)."""
        sc = self.client.scene
        L, W = s.bin
        c = cell_size(s)
        info = s.info
        if full:
            for n in self.ore_nodes:
                n.remove()
            self.ore_nodes = []
            todo = s.placements
        else:
            todo = s.placements[len(self.ore_nodes) :]
        if todo and self.ore_nodes:
            # the previous "last" ore goes back to its own colour
            self.ore_nodes[-1].color = _color(s, s.placements[len(self.ore_nodes) - 1]["ore"])
        for i, p in enumerate(todo):
            V, F = extrude_cells(np.array(p["cells"]), L, c, HEIGHT * c)
            last = i == len(todo) - 1
            color = _color(s, p["ore"])
            self.ore_nodes.append(
                sc.add_mesh_simple(
                    f"/bin/ores/{len(self.ore_nodes)}",
                    V,
                    F,
                    color=brighten(color) if last else color,
                    flat_shading=True,
                )
            )
        if s.placements:
            seg = outline_segments(np.array(s.placements[-1]["cells"]), L, c, HEIGHT * c + 0.002)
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
                color=GHOST_RGB,
                opacity=0.7,
                flat_shading=True,
                cast_shadow=False,
                side="double",
            )
            sc.add_line_segments(
                "/bin/ghost_outline",
                outline_segments(np.asarray(ghost), L, c, HEIGHT * c + 0.004),
                GHOST_EDGE_RGB,
                thickness=0.1 * c,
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
            _color(s, info["ore"]),
            f"current: {info['ore']}",
            c,
        )
        nxt = info["next_ore_matrix"] if s.mode == "op2s" else None
        self._draw_ore(
            "/side/next",
            nxt,
            (left, L * c * 0.2),
            _color(s, info["next_ore"]),
            f"next: {info['next_ore']}",
            c,
        )

    def mark_cell(self, s: Session, x: int, y: int, occupied: bool) -> None:
        """Outline the cell the inspector shows."""
        L, _ = s.bin
        c = cell_size(s)
        z = (HEIGHT * c if occupied else 0.0) + 0.003
        self.client.scene.add_line_segments(
            "/bin/selected",
            outline_segments(np.array([[x, y]]), L, c, z),
            (37, 99, 235),
            thickness=0.1 * c,
        )
