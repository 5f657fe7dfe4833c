"""The Viser view without a browser: mesh and image helpers, and one tab's view driven through
a real Viser server's scene and GUI (messages are queued even with no browser connected)."""

from __future__ import annotations

import contextlib
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from orepack_lab.images import FIT_RGB, _text_width, action_strip, nfm_labels, nfm_montage
from orepack_lab.lab import Lab
from orepack_lab.main import start_view
from orepack_lab.settings import LabSettings
from orepack_lab.view import ClientView, extrude_cells, outline_segments


def _normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_extrude_one_cell_is_a_closed_looking_box():
    V, F = extrude_cells(np.array([[0, 0]]), L=4, c=1.0, h=0.5)
    assert V.shape == (20, 3) and F.shape == (10, 3)  # top + 4 sides, 2 triangles each
    # cell (x=0, y=0) of a 4-row bin sits at the far edge: y in [0, 1] -> world Y in [3, 4]
    assert V[:, 0].min() == 0 and V[:, 0].max() == 1
    assert V[:, 1].min() == 3 and V[:, 1].max() == 4
    centre = V.mean(axis=0)
    tri_centres = V[F].mean(axis=1)
    outward = np.einsum("ij,ij->i", _normals(V, F), tri_centres - centre)
    assert (outward > 0).all()  # every face points away from the box


def test_extrude_merges_inner_sides_and_outline_follows_the_border():
    cells = np.array([[0, 0], [0, 1], [1, 1]])  # an L of three cells
    V, F = extrude_cells(cells, L=3, c=1.0, h=1.0)
    # 3 tops + 8 outer sides (the two shared sides are left out)
    assert len(F) == 2 * (3 + 8)
    seg = outline_segments(cells, L=3, c=1.0, z=1.0)
    assert seg.shape == (8, 2, 3) and np.allclose(seg[:, :, 2], 1.0)


def test_nfm_montage_and_action_strip_are_crisp():
    L, W = 10, 12
    nfm = np.ones((4, L, W), np.float32)
    nfm[0, 5, 3] = 0.0
    img = nfm_montage(
        nfm, canonical=np.array([0, 1, 0, 1]), chosen=(0, 5, 3), ore_shapes=[(2, 2)] * 4
    )
    assert img.dtype == np.uint8 and img.ndim == 3
    f = 150 // 12
    head = 4 + 13 * 2  # two label lines: the duplicates say which rotation they repeat
    # the fitting cell is teal, a solid block of f x f pixels (no smoothing)
    y0, x0 = head + 5 * f + 3, 3 * f + 3
    assert (img[y0, x0] == FIT_RGB).all()
    strip = action_strip(np.arange(4 * W) % 3 == 0, np.linspace(0, 1, 4 * W), 0, W)
    fs = strip.shape[1] // W
    assert strip.shape == (4 * fs, W * fs, 3)
    assert tuple(strip[1, 1]) == (255, 196, 0)  # the chosen action is outlined


@pytest.mark.parametrize("shape", [(20, 20), (40, 20), (20, 40), (512, 8), (1, 1)])
def test_nfm_montage_labels_never_overlap(shape):
    """'k=2 180 deg (same as earlier)' used to run into the k=3 panel: every label now stays
    inside its own slot, so the gap between the two columns of panels stays white."""
    L, W = shape
    img = nfm_montage(np.ones((4, L, W), np.float32), canonical=np.array([0, 1, 0, 1]))
    width = img.shape[1]
    slot = (width - 8) // 2
    gap = img[:, slot : slot + 8]
    assert (gap == 255).all(), "a label or panel runs into the gap between the panels"
    for k in range(4):
        for line in nfm_labels(k, [0, 1, 0, 1][k]):
            assert _text_width(line) + 2 <= slot


class FakeClient:
    """What ClientView uses of a viser ClientHandle, backed by the server's shared APIs."""

    def __init__(self, server):
        self.client_id = 1
        self.gui = server.gui
        self.scene = server.scene
        self.camera = SimpleNamespace(on_update=lambda cb: cb, position=None, look_at=None)
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title, body, **kw):
        self.notes.append((title, body))

    def atomic(self):
        return contextlib.nullcontext()


@pytest.fixture
def view(tmp_path):
    lab = Lab(LabSettings(data_dir=tmp_path, viser_port=0, simulator=False))
    lab.start()
    start_view(lab)
    client = FakeClient(lab.viser.server)
    v = ClientView(lab, client)
    yield v
    v.close()
    lab.stop()


def test_client_view_steps_plays_and_inspects(view):
    s = view.session
    assert s is not None and s.steps == 0 and s.pending is not None
    pending = s.pending.action
    assert view.step()
    assert s.last_action == pending and len(s.placements) == 1
    assert "PD" in view.g_stats.content and "places" in view.g_decision.content
    assert len(view.scene.ore_nodes) == 1
    # click the floor straight down on cell (x=L-1, y=0)
    L, W = s.bin
    c = view.cell
    view._on_floor_click(
        SimpleNamespace(ray_origin=(0.5 * c, 0.5 * c, 1.0), ray_direction=(0.0, 0.0, -1.0))
    )
    assert view.selected == (L - 1, 0)
    assert f"x={L - 1}, y=0" in view.g_cell.content and "k=3" in view.g_cell.content
    # play at full speed for a moment, then pause (the thread stops)
    view.g_speed.value = 30
    view.toggle_play()
    time.sleep(0.6)
    view.pause()
    assert not view.playing.is_set()
    assert s.steps > 1 and len(view.scene.ore_nodes) == len(s.placements)
    names = [t.name for t in threading.enumerate()]
    assert "orepack-viser-play" not in names
    view.reset()
    assert s.steps == 0 and view.scene.ore_nodes == []


def test_client_view_setup_changes_and_refusals(view):
    view.g_mode.value = "op2s"
    view._on_mode()
    assert view.session.mode == "op2s" and "lookahead" in view.g_policy.options
    view.g_bin.value = "1x1"  # too small for the instance's ores
    before = view.session
    view.new_session()
    assert view.session is before and view.client.notes  # refused with a notification
    view.g_bin.value = ""
    view.g_library.value = "library2"
    view._on_library()
    assert view.session.library.name == "library2" and view.session.instance == "E1"
    assert view.arm.reason  # simulator switched off here: the panel says why
    view.lab.user_library.add("mine", ["11", "10"])
    view._rescan()
    assert "user" in view.g_library.options


def test_pause_clears_the_playing_status(view):
    """After Pause the status said 'playing' until the next step."""
    view.g_speed.value = 2
    view.toggle_play()
    deadline = time.monotonic() + 20
    while "playing" not in view.g_stats.content and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "playing" in view.g_stats.content
    view.pause()
    assert "playing" not in view.g_stats.content and "ready" in view.g_stats.content


@pytest.mark.parametrize("text", ["²x5", "20x²", "١٢x١٢", "２０x２０", "20", "axb"])
def test_a_bad_bin_in_the_bin_field_is_notified(view, text):
    """'²x5' used to raise a ValueError in the callback: a traceback in the log and nothing
    in the tab."""
    before = view.session
    view.g_bin.value = text
    view.new_session()
    assert view.session is before
    title, body = view.client.notes[-1]
    assert title == "Cannot start this setup" and "bin size" in body


def test_client_view_agent_search(view):
    view.g_policy.value = "agent"
    view.g_search.value = "top 4"
    view.new_session()
    s = view.session
    assert not view.g_search.disabled
    assert s.search == 4 and s.policy.search == 4 and s.label == "agent + search 4"
    assert "search (mean playout PD)" in view.g_decision.content
    view.g_policy.value = "greedy-reward"  # the search is the agent's: off, and greyed out
    view.new_session()
    assert view.session.search == 0 and view.g_search.disabled


def test_a_tab_session_is_charged_and_a_costly_setup_refused(view):
    """A Viser tab on a 256x256 bin with lookahead took gigabytes outside the budget (issue
    20): its session is now charged like a REST session, and one over the limits is refused
    with a notification naming what fits, the old session kept."""
    from orepack_lab import costs

    store = view.lab.sessions
    s = view.session
    assert s.search == 4  # the tab starts on the lab's default: the agent with its search
    assert store.used_bytes == costs.session_cost(s.policy_name, *s.bin, s.search).bytes
    view.g_mode.value = "op2s"
    view._on_mode()
    before, used = view.session, store.used_bytes
    view.g_bin.value = "256x256"
    view.g_policy.value = "lookahead"  # (its callback may start the setup already)
    view.new_session()
    assert view.session is before and store.used_bytes == used
    title, body = view.client.notes[-1]
    assert title == "Cannot start this setup" and "bins up to" in body, body
    view.close()
    assert store.used_bytes == 0  # closing the tab gives its room back


def test_the_first_view_reads_before_any_step(view, monkeypatch):
    """The empty bin was near-white on Viser's white background until a step placed an ore:
    every frame now gets a slate backdrop that the pale floor stands out from."""
    from orepack_lab.view.scene import BACKDROP_RGB, FLOOR_RGB, backdrop

    def luma(rgb) -> float:
        r, g, b = np.asarray(rgb, np.float64).reshape(-1, 3).mean(axis=0)
        return 0.2126 * r + 0.7152 * g + 0.0722 * b

    img = backdrop()
    assert img.dtype == np.uint8 and img.shape == (64, 2, 3)
    assert tuple(img[0, 0]) == BACKDROP_RGB[0] and tuple(img[-1, 1]) == BACKDROP_RGB[1]
    assert luma(FLOOR_RGB) - luma(img) > 100  # floor against backdrop
    sent: list = []
    sc = view.client.scene
    real = sc.set_background_image
    monkeypatch.setattr(
        sc, "set_background_image", lambda image, **kw: (sent.append(image), real(image, **kw))
    )
    view.new_session()  # a new episode clears the scene: the backdrop comes back with it
    assert sent and sent[-1] is not None and (sent[-1] == img).all()
    assert view.session.steps == 0


def test_the_software_rendering_notice_is_closed():
    """Viser's page raises a notice of its own over the view's top left when WebGL runs in
    software; the lab closes it by its id when the tab connects."""
    from pathlib import Path

    import viser

    from orepack_lab.view.server import SOFTWARE_NOTICE, close_software_notice

    sent: list = []
    client = SimpleNamespace(_websock_connection=SimpleNamespace(queue_message=sent.append))
    assert close_software_notice(client)
    assert type(sent[0]).__name__ == "RemoveNotificationMessage"
    assert sent[0].uuid == SOFTWARE_NOTICE
    assert close_software_notice(SimpleNamespace()) is False  # a Viser without it: no error
    src = Path(viser.__file__).parent / "client" / "src" / "BrowserWarning.tsx"
    if src.exists():  # the id the installed Viser's page uses for that notice
        assert f'"{SOFTWARE_NOTICE}"' in src.read_text()


def test_the_notice_is_closed_again_after_the_tab_connects(monkeypatch):
    """A busy machine's page can raise the notice after the connection's first messages: the
    lab closes it again a little later, only while the tab is still connected."""
    import time

    from orepack_lab.view import server as srv

    monkeypatch.setattr(srv, "NOTICE_RECLOSE_S", (0.05, 0.1))
    sent: list = []
    client = SimpleNamespace(
        client_id=7,
        _websock_connection=SimpleNamespace(queue_message=sent.append),
        gui=SimpleNamespace(add_markdown=lambda *a, **k: None),
    )
    clients = {7: client}
    lab = SimpleNamespace(settings=SimpleNamespace(viser_max_clients=0))  # full: no view
    v = srv.LabViser(lab)
    v.server = SimpleNamespace(get_clients=lambda: dict(clients))
    v._connect(client)
    deadline = time.monotonic() + 10  # the timers fire at 0.05 and 0.1 s; a busy machine is late
    while len(sent) < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.2)  # and nothing more comes
    assert [m.uuid for m in sent] == [srv.SOFTWARE_NOTICE] * 3
    clients.clear()  # the tab left: nothing more is sent to it
    v._connect(client)
    time.sleep(0.5)
    assert len(sent) == 4
