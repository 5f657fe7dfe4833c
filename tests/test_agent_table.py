"""benchmarks/agent_table.py: more episodes later play only the seeds no cached run holds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _table():
    spec = importlib.util.spec_from_file_location(
        "agent_table", ROOT / "benchmarks" / "agent_table.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_more_episodes_play_only_the_missing_seeds(tmp_path):
    t = _table()
    cache = tmp_path / "c" / "runs.json"
    cache.parent.mkdir()
    (cache.parent / "summary.json").write_text('{"mean": 0.9, "rows": [1, 2]}')  # not a cache
    args = ["--library", "library1", "--instances", "S-5-1", "--baseline", "greedy-contact@op1s"]
    args += ["--policies", "bottom-left@op1s", "--seed", "3", "--no-table", "--cache", str(cache)]
    assert t.main([*args, "--episodes", "2"]) == 0
    assert t.main([*args, "--episodes", "3"]) == 0
    keys = sorted(json.loads(cache.read_text()))
    # the second call played seed 5 alone, not seeds 3-5 again (keys carry the code version)
    bl = t.ident("bottom-left@op1s")
    assert bl.startswith("bottom-left@op1s#") and len(bl) == len("bottom-left@op1s#") + 16
    assert keys == [f"{bl}|library1|S-5-1|None|1|5", f"{bl}|library1|S-5-1|None|2|3"]
    pieced = json.loads(cache.read_text())
    fresh = tmp_path / "d" / "runs.json"
    assert t.main([*args[:-1], str(fresh), "--episodes", "3"]) == 0
    whole = json.loads(fresh.read_text())[f"{bl}|library1|S-5-1|None|3|3"]["pd"]
    parts = pieced[f"{bl}|library1|S-5-1|None|2|3"]["pd"]
    parts += pieced[f"{bl}|library1|S-5-1|None|1|5"]["pd"]
    assert parts == whole
    # and a shorter request is served from the cache without playing
    assert t.main([*args, "--episodes", "1", "--cached-only"]) == 0


def test_heldout_cache_keys_keep_the_search_options_and_leave_heuristics_off_the_model():
    """benchmarks/heldout_table.py: ``ckpt=X,search=4`` and ``ckpt=X`` are two cells (the key
    once cut the spec at ``:ckpt=`` and dropped what followed), option order does not matter,
    and a heuristic's key carries no checkpoint hash (swapping the embedded model kept it)."""
    spec = importlib.util.spec_from_file_location(
        "heldout_table", ROOT / "benchmarks" / "heldout_table.py"
    )
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)
    ck = {"runs/x": "h-x", None: "h-default"}  # memoised tensor hashes: no file is read
    key = lambda s: t.cache_key(s, ck, "code", "task", "0+5")  # noqa: E731
    assert key("agent@op1s:ckpt=runs/x,search=4") != key("agent@op1s:ckpt=runs/x")
    assert key("agent@op1s:ckpt=runs/x,search=4") == key("agent@op1s:search=4,ckpt=runs/x")
    assert key("agent@op1s:ckpt=runs/x") != key("agent@op1s")
    assert key("agent@op1s") == "agent@op1s:|h-default|code|task|0+5"
    assert key("greedy-contact@op1s") == "greedy-contact@op1s:|-|code|task|0+5"
    assert key("greedy-contact@op2s") != key("greedy-contact@op1s")


def test_the_reproduce_columns_are_read_by_their_own_spec(tmp_path):
    """``--results``: ``agent@op1s`` is the agent's column and ``agent@op1s:search=4`` its
    search's (both have policy ``agent`` and mode ``op1s``: the search once took both)."""
    t = _table()
    s = t.Shared(str(tmp_path), cached_only=True)
    assert s.methods["agent@op1s"].key == "agent-op1s"
    assert s.methods["agent@op2s"].key == "agent-op2s"
    assert s.methods["agent@op1s:search=4"].key == "agent-search-op1s"
    assert s.methods["agent@op2s:search=4"].key == "agent-search-op2s"
    assert s.methods["dead-contact@op1s"].key == "dead-contact"
    assert s.cell("agent@op1s", "S-5-1", None, 100, 10000) is None  # nothing cached: nothing read
