"""What a benchmark result depends on, for the cache keys of ``orepack reproduce`` and of
``benchmarks/``: the code that decides and plays an episode, and a checkpoint's tensors.

* :func:`code_hash`: the sources in :data:`CODE` hashed on their syntax trees with the
  docstrings dropped (a comment, a docstring or a reformat does not invalidate a result; any
  change to what runs does), and the sample libraries' files by their bytes.
* :func:`tensor_hash`: a checkpoint's weights (names, shapes, values), not its file: the same
  weights saved again, or with other metadata, keep their results.
"""

from __future__ import annotations

import ast
import hashlib
from functools import lru_cache
from pathlib import Path

__all__ = ["CODE", "code_hash", "tensor_hash"]

PACKAGE = Path(__file__).resolve().parent.parent

#: what can change a cell: the env and its rules, the ores and libraries, every policy, the
#: networks and their loading, the episode loops and the cell statistics (paths relative to
#: the package; a folder means every file in it). The CLI, the lab, training, perception,
#: the simulator and the tables' layout cannot.
CODE = (
    "nfm.py", "reward.py", "vector.py", "types.py", "env.py", "rollout.py", "evaluate.py",
    "ores.py", "esicup.py", "generate.py", "candidates.py", "playouts.py", "nn.py",
    "checkpoints.py", "fastplay.py", "_fastplay_kernel.py", "agent/net.py", "agent/policy.py",
    "agent/checkpoint.py", "policies",
    "experiments/rollouts.py", "experiments/statistics.py", "sample_libraries",
)  # fmt: skip


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return tree


def _digest(path: Path) -> bytes:
    data = path.read_bytes()
    if path.suffix == ".py":
        return ast.dump(_strip_docstrings(ast.parse(data, filename=str(path)))).encode()
    return data


@lru_cache(maxsize=8)
def code_hash(*scripts: str | Path) -> str:
    """Hash of :data:`CODE` and of ``scripts`` (a benchmark passes its own file: how it reads
    a policy spec can change a result too); 16 hex digits, computed once per process."""
    h = hashlib.sha256()
    for c in CODE:
        root = PACKAGE / c
        files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
        for p in files:
            if "__pycache__" in p.parts:
                continue
            h.update(str(p.relative_to(PACKAGE)).encode() + b"\0" + _digest(p) + b"\0")
    for p in map(Path, scripts):
        h.update(p.name.encode() + b"\0" + _digest(p) + b"\0")
    return h.hexdigest()[:16]


def tensor_hash(path: str | Path) -> str:
    """Hash of the tensors of a checkpoint (``.safetensors``, or the ``.json`` beside it;
    16 hex digits), "none" when there is no weights file. Read once per file version (the
    harness asks it for every cell of a checkpoint)."""
    w = Path(path).with_suffix(".safetensors").resolve()
    if not w.exists():
        return "none"
    st = w.stat()
    return _tensor_hash(w, st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=256)
def _tensor_hash(w: Path, mtime_ns: int, size: int) -> str:
    from safetensors.numpy import load_file

    h = hashlib.sha256()
    for k, v in sorted(load_file(str(w)).items()):
        h.update(k.encode() + str(v.dtype).encode() + str(tuple(v.shape)).encode() + v.tobytes())
    return h.hexdigest()[:16]
