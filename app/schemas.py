"""Request bodies of the API (pydantic; unknown fields and wrong types are refused with 422)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator

__all__ = [
    "SessionCreate",
    "StepRequest",
    "GameCreate",
    "MoveRequest",
    "OreCreate",
    "SessionOut",
    "SessionState",
    "GameOut",
    "OreOut",
]

Seed = Annotated[StrictInt, Field(ge=0, le=2**31 - 1)]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SessionCreate(_Body):
    library: str = Field("library1", max_length=64, description="sample library or 'user'")
    instance: str | None = Field(
        "S-5-1", max_length=64, description="instance id, or null for every ore of the library"
    )
    bin: str | None = Field(None, max_length=16, description="LxW; default: the instance's bin")
    mode: Literal["op1s", "op2s"] = "op1s"
    policy: str | None = Field(
        None,
        max_length=120,
        description="policy name, a checkpoint file of the user folder, 'human', or null for "
        "the lab's default",
    )
    seed: Seed | None = Field(None, description="seed of the ore stream; random when null")


class StepRequest(_Body):
    action: StrictInt | None = Field(
        None, description="a = rotation*W + column; omit to let the policy decide"
    )


class GameCreate(_Body):
    library: str = Field("library1", max_length=64)
    instance: str | None = Field("S-5-1", max_length=64)
    mode: Literal["op1s", "op2s"] = "op1s"
    seed: Seed | None = None
    policy: str | None = Field(None, max_length=120)
    player: str = Field("player", min_length=1, max_length=40)

    @field_validator("player")
    @classmethod
    def _player(cls, v: str) -> str:
        v = " ".join(v.split())
        if not v or not v.isprintable():
            raise ValueError("player name must be printable and not blank")
        return v


class MoveRequest(_Body):
    rotation: StrictInt = Field(..., description="0..3 (counter-clockwise quarter turns)")
    column: StrictInt = Field(..., description="0..W-1, the column of the ore's left edge")


class OreCreate(_Body):
    name: str = Field(..., max_length=40)
    rows: list[Annotated[str, Field(max_length=64)]] = Field(..., max_length=64)
    kind: Literal["drawn", "photo"] = "drawn"


# ---------------------------------------------------------------------------- responses
# Documented in the OpenAPI schema; the routes send them with ``fast_json`` (see deps.py).


class OreOut(BaseModel):
    id: str
    rows: list[str]
    area: int
    rotations: list[list[str]] = Field(description="numpy.rot90(m, k) for k = 0..3")


class Placement(BaseModel):
    ore: str
    action: int
    cells: list[list[int]]


class SessionState(BaseModel):
    library: str
    instance: str | None
    bin_size: list[int] = Field(description="[L, W]")
    mode: str
    policy: str
    seed: int
    bin: list[str] = Field(description="L rows of W characters 0/1 (x = 0 is the top)")
    ore: OreOut | None = Field(description="the current ore (null when the episode is over)")
    next_ore: OreOut | None
    nfm: list[list[list[float]]] | None = Field(description="4 x L x W no-fit matrices")
    mask: list[bool] = Field(description="4W booleans, a = rotation * W + column")
    probabilities: list[float] | None = Field(
        description="the policy's pending decision over the 4W actions (learned / random)"
    )
    value: float | None = Field(description="the critic's value of the state (learned)")
    scores: list[float | None] | None = Field(
        description="per-action heuristic scores (null where masked)"
    )
    action: int | None = Field(description="the action the policy will play on step {}")
    pending_cells: list[list[int]] | None = Field(description="cells that action fills")
    decision_ms: float | None
    last_action: int | None
    last_cells: list[list[int]] = Field(description="cells the last step filled")
    last_valid: bool | None
    placements: list[Placement]
    pd: float
    pd_history: list[float]
    placed: int
    misfits: int
    dangerous: int
    steps: int
    done: bool


class SessionOut(BaseModel):
    id: str
    state: SessionState


class GameOut(BaseModel):
    id: str
    player: str
    done: bool
    human: SessionState
    agent: SessionState
