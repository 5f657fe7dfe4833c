"""Request bodies of the API (pydantic; unknown fields and wrong types are refused with 422)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator

__all__ = [
    "ErrorBody",
    "error_responses",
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


#: the agent's decision-time rollout search over its top N candidates (docs/agent.md)
Search = Annotated[
    StrictInt,
    Field(
        ge=0,
        le=8,
        description="the policy 'agent' only: decision-time rollout search over its top N "
        "candidates (0: none; docs/agent.md)",
    ),
]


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
    search: Search = 0


MAX_SIDE = 512  # the largest bin side (orepack.ores.parse_bin)


class StepRequest(_Body):
    action: Annotated[StrictInt, Field(ge=0, le=4 * MAX_SIDE - 1)] | None = Field(
        None,
        description="a = rotation*W + column (0..4W-1; 409 when masked); omit to let the "
        "policy decide",
    )


class GameCreate(_Body):
    library: str = Field("library1", max_length=64)
    instance: str | None = Field("S-5-1", max_length=64)
    mode: Literal["op1s", "op2s"] = "op1s"
    seed: Seed | None = None
    policy: str | None = Field(None, max_length=120)
    search: Search = 0
    player: str = Field("player", min_length=1, max_length=40)
    study: str | None = Field(
        None,
        min_length=1,
        max_length=64,
        description="a study's id: the participant's next seed of that study (the study sets "
        "library, instance, mode, seed, policy and search; leave them out)",
    )

    @field_validator("player")
    @classmethod
    def _player(cls, v: str) -> str:
        v = " ".join(v.split())
        if not v or not v.isprintable():
            raise ValueError("player name must be printable and not blank")
        return v


class MoveRequest(_Body):
    rotation: StrictInt = Field(
        ..., ge=0, le=3, description="0..3 (counter-clockwise quarter turns)"
    )
    column: StrictInt = Field(
        ..., ge=0, le=MAX_SIDE - 1, description="0..W-1, the column of the ore's left edge"
    )


class OreCreate(_Body):
    name: str = Field(..., max_length=40)
    rows: list[Annotated[str, Field(max_length=64)]] = Field(
        ..., max_length=64, description="rows of '0'/'1'; the 1s must be one 4-connected piece"
    )
    kind: Literal["drawn", "photo"] = "drawn"

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        # '.' and '..' are path segments: a browser normalises DELETE /api/ores/.. away,
        # so such an ore could never be deleted
        if v.strip() and set(v.strip()) == {"."}:
            raise ValueError("an ore name cannot be only dots ('.', '..')")
        return v


# ---------------------------------------------------------------------------- errors


class FieldError(BaseModel):
    loc: list[str | int] = Field(description="where: 'body', then the field (and index)")
    msg: str


class ErrorBody(BaseModel):
    """The body of every error the lab answers (4xx and 503)."""

    detail: str = Field(description="one line saying what is wrong")
    errors: list[FieldError] | None = Field(
        None, description="each failed field, when the request did not validate (422)"
    )


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for these error statuses, all with :class:`ErrorBody`."""
    what = {
        400: "malformed request (a bad Content-Length)",
        401: "this lab asks for its token (Authorization: Bearer, ?token= or its cookie)",
        403: "refused: another client's ore, or a Host or Origin the lab does not serve",
        404: "no such session, game, ore or checkpoint (or another client's)",
        409: "refused by the current state: a masked move, a finished episode, a taken name",
        413: "request body or upload too large, or a bin over the memory budget",
        415: "not a PNG or JPEG",
        422: "invalid input (the message says which field and why)",
        429: "the lab is full: every session it can hold is in use",
        503: "a part of the lab that is not installed",
    }
    return {c: {"model": ErrorBody, "description": what[c]} for c in codes}


# ---------------------------------------------------------------------------- responses
# Documented in the OpenAPI schema; the routes send them with ``fast_json`` (see deps.py).


class OreOut(BaseModel):
    id: str
    rows: list[str]
    area: int
    rotations: list[list[str]] = Field(description="numpy.rot90(m, k) for k = 0..3")
    canonical: list[int] = Field(
        description="for each rotation k the smallest j with the same rotated matrix: the "
        "move in rotation k is action canonical[k]*W + column (duplicates are masked)"
    )


class Placement(BaseModel):
    ore: str
    action: int
    rotation: int
    column: int
    row: int = Field(description="landing row x of the rotated ore's upper-left cell")
    cells: list[list[int]]


class PendingPlacement(BaseModel):
    """The pending decision decoded (orepack.types.Placement)."""

    action: int
    rotation: int
    column: int
    row: int = Field(description="landing row, -1 when the ore fits nowhere in that column")
    canonical: int
    allowed: bool
    cells: list[list[int]]


class SessionState(BaseModel):
    library: str
    instance: str | None
    bin_size: list[int] = Field(description="[L, W]")
    mode: str
    policy: str = Field(description="who plays: the policy, with ' + search N' when it searches")
    search: int = Field(description="the agent's decision-time search over its top N (0: none)")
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
    placement: PendingPlacement | None = Field(description="that action decoded")
    landing: list[list[int]] | None = Field(
        description="4 x W: landing row of each (rotation, column), -1 where it fits nowhere"
    )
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
