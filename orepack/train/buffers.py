"""Compact storage of observations (rollouts, experience pools, replay buffers).

Bins are stored as uint8 and NFMs as float16 (their zeros, which decide the landing rows and
the mask, are exact in float16; the other values k/area lose nothing that matters), so a
60x60 pool of a few thousand states stays within a few hundred MB. Masks are part of the
data (sb3-contrib's MaskablePPO): stored with each state and re-applied at update time.
"""

from __future__ import annotations

import torch

__all__ = ["ObsStore"]


class ObsStore:
    """``capacity`` observations, written and read by index.

    Args:
        capacity: number of slots.
        example: one observation batch (``engine_obs``) giving the keys and per-state shapes.
        device: where the storage lives.
    """

    DTYPES = {
        "bin": torch.uint8,
        "nfm": torch.float16,
        "next_nfm": torch.float16,
        "ore": torch.uint8,
        "action_mask": torch.bool,
    }

    def __init__(
        self, capacity: int, example: dict[str, torch.Tensor], device: torch.device | str = "cpu"
    ):
        self.capacity = int(capacity)
        self.data = {
            k: torch.zeros((self.capacity, *v.shape[1:]), dtype=self.DTYPES[k], device=device)
            for k, v in example.items()
        }

    @classmethod
    def from_data(cls, data: dict[str, torch.Tensor]) -> ObsStore:
        """A store around existing storage tensors (e.g. rollouts merged from workers)."""
        self = cls.__new__(cls)
        self.capacity = len(next(iter(data.values())))
        self.data = data
        return self

    def put(
        self, idx: torch.Tensor, obs: dict[str, torch.Tensor], rows: torch.Tensor | None = None
    ) -> None:
        """Write ``obs`` (rows ``rows`` of it, default all) into slots ``idx``."""
        for k, store in self.data.items():
            v = obs[k] if rows is None else obs[k][rows]
            store[idx] = v.to(store.dtype)

    def get(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """The observations at ``idx`` as float tensors (the mask as bool)."""
        return {k: (v[idx] if k == "action_mask" else v[idx].float()) for k, v in self.data.items()}
