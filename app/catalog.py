"""What the lab offers: libraries (the samples and the user library), instances and policies.

Nothing from a request reaches the filesystem unchecked: a library is a sample name or
``user``; a policy is an allow-listed name (the defaults and the heuristics, probed at start
so only those that load are offered) or the plain file name of a checkpoint inside the user
data folder's ``checkpoints/`` (no separators, resolved and checked to stay inside it).
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orepack.errors import OrepackError
from orepack.ores import Instance, Library, load_instances, load_library, sample_names
from orepack.policies import AGENT, LEARNED, POLICY_NAMES, make_policy

from .errors import NotFound
from .store import USER_LIBRARY, UserLibrary

__all__ = ["Catalog", "PolicyInfo", "HUMAN"]

log = logging.getLogger("orepack.lab")

HUMAN = "human"
"""Policy name of a session where a person makes every move."""

_CKPT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,100}\.(json|safetensors)$")


@dataclass
class PolicyInfo:
    """One policy the lab can play, as listed by ``GET /api/policies``."""

    name: str
    kind: str  # "heuristic", "learned", "checkpoint"
    modes: list[str] = field(default_factory=list)
    available: bool = True
    reason: str | None = None  # why it is unavailable

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "modes": self.modes,
            "available": self.available,
            "reason": self.reason,
        }


class Catalog:
    """Libraries, instances and policies of one lab.

    Args:
        user: the persisted user library.
        checkpoints_dir: folder of user checkpoints offered by file name.
    """

    def __init__(self, user: UserLibrary, checkpoints_dir: Path):
        self.user = user
        self.checkpoints_dir = checkpoints_dir
        self.samples: dict[str, Library] = {n: load_library(n) for n in sample_names()}
        self.instances: dict[str, Instance] = load_instances()
        self.policies: dict[str, PolicyInfo] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ libraries
    def library_names(self) -> list[str]:
        names = list(self.samples)
        if self.user.library() is not None:
            names.append(USER_LIBRARY)
        return names

    def library(self, name: Any) -> Library:
        """A library by lab name (a sample or ``user``).

        Raises:
            OrepackError: unknown name, or the user library has no ore yet.
        """
        if not isinstance(name, str):
            raise OrepackError("'library' must be a string")
        if name in self.samples:
            return self.samples[name]
        if name == USER_LIBRARY:
            lib = self.user.library()
            if lib is None:
                raise OrepackError("the user library is empty: draw or upload an ore first")
            return lib
        raise OrepackError(f"unknown library {name!r}; known: {', '.join(self.library_names())}")

    def instances_of(self, library: str) -> list[Instance]:
        return [i for i in self.instances.values() if i.library == library]

    def libraries_json(self) -> list[dict[str, Any]]:
        out = []
        for name in self.library_names():
            lib = self.library(name)
            out.append(
                {
                    "name": name,
                    "source": "user" if name == USER_LIBRARY else "sample",
                    "unit_length_mm": lib.unit_length_mm,
                    "bins": {k: list(v) for k, v in lib.bins.items()},
                    "default_bin": list(lib.default_bin),
                    "ores": [
                        {
                            "id": o.id,
                            "rows": o.rows,
                            "kind": o.kind,
                            "area": o.area,
                            "train_only": o.train_only,
                        }
                        for o in lib.ores
                    ],
                    "instances": [i.to_json() for i in self.instances_of(name)],
                }
            )
        return out

    # ------------------------------------------------------------------ policies
    def probe_policies(self) -> None:
        """Try every allow-listed policy in both modes; keep what loads (done in the lifespan,
        so a missing default checkpoint shows as unavailable instead of failing a request)."""
        found: dict[str, PolicyInfo] = {}
        for name in POLICY_NAMES:
            kind = "learned" if name in LEARNED + AGENT else "heuristic"
            info = PolicyInfo(name, kind)
            reasons = []
            for mode in ("op1s", "op2s"):
                try:
                    make_policy(name, library="library1", mode=mode)
                    info.modes.append(mode)
                except OrepackError as e:
                    reasons.append(str(e))
                except Exception as e:  # a broken model must not take the lab down
                    log.warning("policy %s (%s) failed to load: %r", name, mode, e)
                    reasons.append(f"failed to load ({e.__class__.__name__}: {e})")
            if not info.modes:
                info.available = False
                info.reason = reasons[0] if reasons else "does not load"
            found[name] = info
        with self._lock:
            self.policies = found

    def checkpoint_files(self) -> list[str]:
        """Checkpoint file names (``.json``) in the user checkpoints folder."""
        d = self.checkpoints_dir
        if not d.is_dir():
            return []
        return sorted(p.name for p in d.glob("*.json") if _CKPT_NAME.match(p.name))

    def policies_json(self) -> list[dict[str, Any]]:
        out = [p.to_json() for p in self.policies.values()]
        out += [
            PolicyInfo(f, "checkpoint", ["op1s", "op2s"]).to_json() for f in self.checkpoint_files()
        ]
        return out

    def resolve_policy(self, name: Any) -> str:
        """Map a requested policy to what :func:`make_policy` may receive: an allow-listed
        name, or the absolute path of a checkpoint inside the checkpoints folder.

        Raises:
            OrepackError: anything else (unknown names, paths, files outside the folder).
        """
        if not isinstance(name, str) or not name:
            raise OrepackError("'policy' must be a policy name or a checkpoint file name")
        info = self.policies.get(name)
        if info is not None:
            if not info.available:
                raise OrepackError(f"policy {name!r} is unavailable: {info.reason}")
            return name
        if _CKPT_NAME.match(name):
            root = self.checkpoints_dir.resolve()
            path = (root / name).resolve()
            if path.parent != root or not path.is_file():
                raise NotFound(f"no checkpoint {name!r} in the lab's checkpoints folder")
            return str(path)
        known = [p for p, i in self.policies.items() if i.available] + self.checkpoint_files()
        raise OrepackError(f"unknown policy {name!r}; available: {', '.join(known)}")

    def make(
        self,
        name: str,
        library: Library,
        mode: str,
        bin: tuple[int, int],
        search: int = 0,
        instance: str | None = None,
        build: Callable[..., Any] = make_policy,
    ) -> Any:
        """A fresh policy for one session (policies may keep per-episode state); ``search``:
        the agent's decision-time search over its top N candidates (refused for the others).

        The policy gets the library itself and the instance: the agent's OP-1s chance terms
        and its search's sampled futures, and the planners, draw from the pool actually
        played (a user library's own ores, an instance's pool), while learned defaults are
        still matched by the library's name (the user library has none of its own, so the
        nearest model by bin is taken). ``build``: what builds it from the resolved name and
        the keyword arguments (:func:`orepack.policies.make_policy` here; the lab passes a
        policy worker's board factory, :meth:`app.policy_workers.PolicyPool.board`), its
        errors answered as this process's are.
        """
        target = self.resolve_policy(name)
        t = time.perf_counter()
        try:
            pol = build(
                target, library=library, mode=mode, bin=bin, search=search, instance=instance
            )
        except OrepackError as e:
            # the answer names the checkpoint by its file name, not by a server path
            msg = str(e)
            for d in {str(self.checkpoints_dir.resolve()), str(self.checkpoints_dir)}:
                msg = msg.replace(d + "/", "checkpoints/").replace(d, "checkpoints")
            e.args = (msg,)
            raise
        except Exception as e:
            log.warning("policy %s failed to load: %r", name, e)
            raise OrepackError(f"policy {name!r} failed to load ({e.__class__.__name__})") from e
        log.debug("policy %s built in %.1f ms", name, 1000 * (time.perf_counter() - t))
        return pol
