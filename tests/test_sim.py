"""The simulated cell: ore geometry, a short headless pick-and-place episode, the failure
checks, the mirror for the lab, and the ``orepack sim`` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("pybullet")

from orepack.ores import load_library, random_ore  # noqa: E402
from orepack.sim.geometry import BinGrid, cell_offsets, merge_rectangles, ore_mesh  # noqa: E402

pytestmark = pytest.mark.sim

CONTRACT_KEYS = {
    "steps",
    "pd",
    "irregular_ores",
    "perceived_bin_accuracy",
    "placement_error_cells_max",
    "step_s_median",
    "phase_s",
    "failures",
}


# ---------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("seed", range(12))
def test_rectangles_cover_the_ore_exactly(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 7))
    m = random_ore(rng, (n, n), convex=bool(seed % 2)).matrix
    cover = np.zeros(m.shape, int)
    for i0, j0, h, w in merge_rectangles(m):
        cover[i0 : i0 + h, j0 : j0 + w] += 1
    assert np.array_equal(cover, m.astype(int))  # every 1-cell once, no 0-cell


def test_concave_ore_keeps_its_notch():
    m = np.array([[1, 0, 1], [1, 1, 1]], np.uint8)  # a U: the notch must stay open
    rects = merge_rectangles(m)
    assert len(rects) == 3
    assert all(not (i0 == 0 and j0 <= 1 < j0 + w) for i0, j0, h, w in rects)


@pytest.mark.parametrize("rows", [["110", "011"], ["101", "111"], ["0110", "1111", "0111"]])
def test_ore_mesh_is_the_extruded_outline(rows):
    m = np.array([[c == "1" for c in r] for r in rows], np.uint8)
    c, t = 0.02, 0.008
    mesh = ore_mesh(m, c, t)
    merged = mesh.copy()
    merged.merge_vertices()  # the mesh comes face-unmerged (flat shading)
    assert merged.is_watertight
    assert mesh.volume == pytest.approx(m.sum() * c * c * t, rel=1e-6)
    lo, hi = mesh.bounds
    h, w = m.shape
    assert np.allclose(lo, [-w * c / 2, -h * c / 2, 0])
    assert np.allclose(hi, [w * c / 2, h * c / 2, t])
    inset = ore_mesh(m, c, t, inset=0.001)
    assert inset.volume < mesh.volume


def test_grid_maps_cells_and_back():
    g = BinGrid(L=5, W=7, cell=0.03, origin=(0.3, 0.1), floor_z=0.0)
    xy = g.cell_center(2, 3)
    assert np.allclose(g.world_to_cell(xy), [2.5, 3.5])
    # a 2x3 box at (1, 2): its centre is the mean of its cell centres
    centers = np.array([g.cell_center(1 + i, 2 + j) for i in range(2) for j in range(3)])
    assert np.allclose(g.box_center(1, 2, 2, 3), centers.mean(axis=0))
    # rot90 (counter-clockwise on the page) is +90 degrees about +Z in the world
    m = np.array([[1, 1, 0], [0, 1, 1]], np.uint8)
    offs = cell_offsets(m, 1.0)
    R = np.array([[0, -1], [1, 0]])
    assert {tuple(np.round(v, 6)) for v in offs @ R.T} == {
        tuple(np.round(v, 6)) for v in cell_offsets(np.rot90(m), 1.0)
    }


# ---------------------------------------------------------------------------- the cell
@pytest.fixture(scope="module")
def episode():
    """A short headless episode on a small bin (the first three ores of S-5-1)."""
    from orepack.sim import SimSession

    s = SimSession()
    s.reset("library1", "S-5-1", "bottom-left", seed=3, bin=(8, 8), max_steps=3)
    steps = []
    while not s.done:
        steps.append(s.step())
    yield s, steps
    s.close()


def test_short_episode_places_every_ore(episode):
    s, steps = episode
    lib = load_library("library1")
    assert len(steps) == 3
    for st in steps:
        assert st.failure is None, st.failure
        assert st.env_valid
        assert st.placement_error_cells <= 0.5
        assert st.bin_accuracy >= 0.98
        # the matrix was perceived from the image: it is the library ore in some quarter turn
        m0 = lib[st.ore_id].matrix
        assert any(np.array_equal(np.rot90(m0, k), st.perceived_ore) for k in range(4))
        assert st.images["ore"].shape[2] == 3 and st.images["bin"].dtype == np.uint8
        assert st.decision.scores is not None
        assert set(st.phase_s) == {"perceive", "decide", "move"}
        assert st.sim_steps > 0
    assert np.array_equal(steps[-1].perceived_bin, steps[-1].true_bin)
    # the move the arm made is the decision's placement, and the referee filled those cells
    before = np.zeros_like(steps[0].true_bin)
    for st in steps:
        pl = st.decision.placement
        assert pl is not None and pl.action == st.decision.action
        assert (st.rotation, st.column, st.row) == (pl.rotation, pl.column, pl.row)
        new = {tuple(int(v) for v in c) for c in np.argwhere(st.true_bin > before)}
        assert new == set(pl.cells)
        before = st.true_bin
    # summarize copies the meta it is given and does not change it
    from orepack.sim import summarize

    meta = s.meta()
    assert summarize([steps], meta)["irregular_ores"] == 3 and meta == s.meta()
    summ = s.summary()
    assert CONTRACT_KEYS <= set(summ)
    assert summ["failures"] == 0 and summ["steps"] == 3 and summ["irregular_ores"] == 3
    json.dumps(summ)
    json.dumps(steps[0].to_json())


def test_failure_checks_catch_a_displaced_ore(episode):
    import pybullet as p

    from orepack.sim.checks import check_placement

    s, steps = episode
    sc = s.scene
    ob = [o for o in sc.ores if o.placed][-1]
    target = steps[-1].target
    err, failure, _ = check_placement(sc, ob, target, s.cfg)
    assert failure is None and err <= 0.5
    # push it 0.7 cells sideways: off target
    pos, orn = p.getBasePositionAndOrientation(ob.body, physicsClientId=sc.client)
    p.resetBasePositionAndOrientation(
        ob.body, [pos[0] + 0.7 * sc.cell, pos[1], pos[2]], orn, physicsClientId=sc.client
    )
    err, failure, _ = check_placement(sc, ob, target, s.cfg)
    assert failure == "off-target" and err > 0.5
    # lay it on top of another ore: not flat / overlapping
    other = [o for o in sc.ores if o.placed and o is not ob][0]
    opos, _ = p.getBasePositionAndOrientation(other.body, physicsClientId=sc.client)
    p.resetBasePositionAndOrientation(
        ob.body, [opos[0], opos[1], opos[2]], orn, physicsClientId=sc.client
    )
    moved = dict(target, position=[opos[0], opos[1], target["position"][2]])
    _, failure, _ = check_placement(sc, ob, dict(moved, yaw=target["yaw"]), s.cfg)
    assert failure in ("overlap", "not-flat", "off-target")
    p.resetBasePositionAndOrientation(ob.body, pos, orn, physicsClientId=sc.client)


def test_link_poses_mirror_the_cell(episode):
    s, _ = episode
    parts = s.link_poses()
    names = [q["name"] for q in parts]
    assert len(names) == len(set(names))
    kinds = {q["kind"] for q in parts}
    assert {"box", "mesh", "marker"} <= kinds
    arm = [q for q in parts if q["name"].startswith("arm/")]
    ores = [q for q in parts if q["name"].startswith("ore/")]
    assert len(arm) >= 9 and len(ores) == len(s.scene.ores)
    for q in parts:
        assert len(q["position"]) == 3 and len(q["rgba"]) == 4
        assert math.isclose(float(np.linalg.norm(q["quaternion_wxyz"])), 1.0, abs_tol=1e-6)
        if q["kind"] == "mesh":
            V, F = np.asarray(q["vertices"]), np.asarray(q["faces"])
            assert V.ndim == 2 and V.shape[1] == 3 and F.max() < len(V)
        elif q["kind"] == "box":
            assert len(q["dimensions"]) == 3
    light = s.link_poses(geometry=False)
    assert [q["name"] for q in light] == names
    assert all("vertices" not in q for q in light)
    # an ore's mirrored mesh sits where PyBullet has it: its centre over its target cells
    ore = ores[-1]
    assert ore["placed"]
    g = s.scene.grid
    rc = g.world_to_cell(np.asarray(ore["position"][:2]))
    assert 0 <= rc[0] <= g.L and 0 <= rc[1] <= g.W


def test_op2s_perceives_the_next_ore_on_a_second_pad():
    from orepack.sim import SimSession

    with SimSession() as s:
        s.reset("library1", "S-5-1", "lookahead", seed=1, bin=(8, 8), mode="op2s", max_steps=2)
        assert len(s.scene.pads) == 2
        st = s.step()
        assert st.perceived_next is not None and st.failure is None
        lib = load_library("library1")
        cur = s._info["ore"]  # the referee's next ore of that step is its current one now
        assert any(
            np.array_equal(np.rot90(lib[cur].matrix, k), st.perceived_next) for k in range(4)
        )


def test_decision_without_placement_and_a_wrong_one():
    """A policy that leaves the placement out gets its action decoded by the contract; a
    placement that is not the move of the action is refused."""
    import dataclasses

    from orepack.policies import make_policy
    from orepack.sim import SimError, SimSession

    class Bare:
        name, modes = "bare", ("op1s",)

        def __init__(self, shift: int = 0):
            self.inner, self.shift = make_policy("bottom-left"), shift

        def reset(self, seed=None):
            self.inner.reset(seed)

        def decide(self, obs, info):
            d = self.inner.decide(obs, info)
            if not self.shift:
                return dataclasses.replace(d, placement=None)
            return dataclasses.replace(d, action=d.action + self.shift)

    with SimSession() as s:
        s.reset("library1", "S-5-1", Bare(), seed=0, bin=(6, 6), max_steps=1)
        st = s.step()
        assert st.failure is None and st.env_valid and st.decision.placement is None
        assert st.rotation * 6 + st.column == st.decision.action and st.row >= 0
        s.reset("library1", "S-5-1", Bare(shift=1), seed=0, bin=(6, 6), max_steps=1)
        with pytest.raises(SimError, match="placement of action"):
            s.step()


def test_sim_refuses_bad_input():
    from orepack.cli import main

    assert main(["sim", "--policy", "no-such-policy", "--json"]) == 2
    assert main(["sim", "--library", "no-such-library", "--policy", "bottom-left"]) == 2


def test_run_episodes_records_frames(tmp_path):
    from orepack.sim import run_episodes

    res = run_episodes(
        "library1", "S-5-1", "greedy-contact", 1, seed=0, bin=(6, 6), max_steps=1, record=tmp_path
    )
    assert CONTRACT_KEYS <= set(res)
    assert res["steps"] == 1 and res["failures"] == 0
    frames = sorted((tmp_path / "frames").glob("third_*.png"))
    assert frames and (tmp_path / "frames" / "camera_0000_bin.png").exists()
    assert (tmp_path / "episode.gif").stat().st_size > 1000
    ends = json.loads((tmp_path / "frames" / "steps.json").read_text())["step_ends"]
    assert ends == [len(frames)]
