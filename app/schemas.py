"""Request bodies of the API (pydantic; unknown fields and wrong types are refused with 422)."""

from __future__ import annotations

import re
import unicodedata
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    StrictBool,
    StrictInt,
    Tag,
    field_validator,
)

__all__ = [
    "ErrorBody",
    "error_responses",
    "SessionCreate",
    "StepRequest",
    "GameCreate",
    "StudyGameCreate",
    "GameBody",
    "BODY_TAGS",
    "BIN_PATTERN",
    "Bin",
    "MoveRequest",
    "OreCreate",
    "SessionOut",
    "SessionState",
    "GameOut",
    "OreOut",
]


def _integral(v: Any) -> Any:
    """JSON has one number type: ``206.0`` is the integer 206 (as the JSON Schema of the API
    says); ``206.5``, ``true`` and ``"206"`` stay refused."""
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


#: an integer as JSON Schema means it: 206 or 206.0, never a bool or a string (the bounds go
#: before the validator, so that the schema shows them as minimum/maximum)
Int = Annotated[StrictInt, BeforeValidator(_integral)]

Seed = Annotated[StrictInt, Field(ge=0, le=2**31 - 1), BeforeValidator(_integral)]


#: the agent's decision-time rollout search over its top N candidates (docs/agent.md)
Search = Annotated[
    StrictInt,
    Field(
        ge=0,
        le=8,
        description="the policy 'agent' only: decision-time rollout search over its top N "
        "candidates (0: none; docs/agent.md)",
    ),
    BeforeValidator(_integral),
]


# Scripts that are written together: Japanese (kanji and both kana), Korean (hangul and hanja).
_SCRIPT_SETS = ({"CJK", "HIRAGANA", "KATAKANA"}, {"HANGUL", "CJK"})


def _script(ch: str) -> str:
    """The script of a letter, from its Unicode name (``LATIN SMALL LETTER A`` -> LATIN)."""
    name = unicodedata.name(ch, "")
    return name.split(" ", 1)[0] if name else "UNKNOWN"


def player_name(v: str) -> str:
    """A player name as the leaderboard shows it: NFKC-normalised (``𝕒𝕕𝕞𝕚𝕟`` and ``ａｄｍｉｎ``
    are ``admin``), runs of white space as one space, printable, and its letters all of one
    script (``аdmin`` with a Cyrillic ``а`` is refused: it would pass for ``admin``).

    Raises:
        ValueError: blank, unprintable, too long once normalised, or letters of two scripts.
    """
    v = " ".join(unicodedata.normalize("NFKC", v).split())
    if not v or not v.isprintable():
        raise ValueError("player name must be printable and not blank")
    if len(v) > 40:
        raise ValueError("player name is over 40 characters once normalised")
    scripts = {_script(c) for c in v if c.isalpha()}
    if len(scripts) > 1 and not any(scripts <= s for s in _SCRIPT_SETS):
        raise ValueError(
            "player name mixes letters of several scripts ("
            + ", ".join(sorted(s.title() for s in scripts))
            + "): write it in one script, so it cannot pass for another name"
        )
    return v


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _policy_pattern() -> str:
    """The policy names the API takes: the library's policies, ``human``, the file name of a
    checkpoint of the user folder (404 when there is none), or empty for the default."""
    from orepack.policies import POLICY_NAMES

    names = [*POLICY_NAMES, "human"]
    assert all(re.fullmatch(r"[a-z0-9-]+", n) for n in names)  # no escaping needed
    names = "|".join(names)
    # empty (like null): the lab's default
    return rf"^(|{names}|[A-Za-z0-9][A-Za-z0-9._-]{{0,100}}\.(json|safetensors))$"


POLICY_PATTERN = _policy_pattern()

MAX_SIDE = 512  # the largest bin side (orepack.ores.parse_bin)

#: one side of a bin: 1..MAX_SIDE (512) in decimal, without a leading zero
_BIN_SIDE = r"(?:[1-9]|[1-9][0-9]|[1-4][0-9]{2}|50[0-9]|51[0-2])"
#: a bin ``LxW`` as the API takes it (each side 1..512, no sign, space or leading zero), or
#: empty for the default; what orepack.ores.parse_bin also reads (' 20 X 20', '020x20') is
#: refused here, so that the schema and the lab agree on every string
BIN_PATTERN = rf"^(|{_BIN_SIDE}x{_BIN_SIDE})$"
_BIN_RE = re.compile(BIN_PATTERN)


def check_bin(v: str) -> str:
    """``v`` if it is a bin the API takes (:data:`BIN_PATTERN`).

    Raises:
        ValueError: anything else (the message gives the form).
    """
    if not _BIN_RE.fullmatch(v):  # fullmatch: no newline after the end either
        raise ValueError(
            "bin must be of the form LxW (for example 20x20), each side 1..512 written "
            "without leading zeros"
        )
    return v


#: a bin as the request bodies and forms take it (the pattern is checked, not only shown)
Bin = Annotated[
    str, Field(max_length=7, json_schema_extra={"pattern": BIN_PATTERN}), AfterValidator(check_bin)
]


class SessionCreate(_Body):
    library: str = Field("library1", max_length=64, description="sample library or 'user'")
    instance: str | None = Field(
        "S-5-1", max_length=64, description="instance id, or null for every ore of the library"
    )
    bin: Bin | None = Field(
        None, description="LxW, each side 1..512 (20x20); null or empty: the instance's bin"
    )
    mode: Literal["op1s", "op2s"] = "op1s"
    policy: str | None = Field(
        None,
        max_length=120,
        # in the schema only: the lab's own check names what is available
        json_schema_extra={"pattern": POLICY_PATTERN},
        description="policy name, a checkpoint file of the user folder, 'human', or null for "
        "the lab's default",
    )
    seed: Seed | None = Field(None, description="seed of the ore stream; random when null")
    search: Search | None = Field(
        None,
        description="the policy 'agent' only: decision-time rollout search over its top N "
        "candidates (0: none); null or left out: the lab's default, the agent's search where "
        "its decision fits the budget (GET /api/lab: default_search), else none",
    )


class StepRequest(_Body):
    action: (
        Annotated[StrictInt, Field(ge=0, le=4 * MAX_SIDE - 1), BeforeValidator(_integral)] | None
    ) = Field(
        None,
        description="a = rotation*W + column (0..4W-1; 409 when masked); omit to let the "
        "policy decide",
    )


#: a player's name, as :func:`player_name` normalises it
Player = Annotated[str, Field(min_length=1, max_length=40), AfterValidator(player_name)]


class GameCreate(_Body):
    library: str = Field("library1", max_length=64)
    instance: str | None = Field("S-5-1", max_length=64)
    mode: Literal["op1s", "op2s"] = "op1s"
    seed: Seed | None = None
    policy: str | None = Field(None, max_length=120, json_schema_extra={"pattern": POLICY_PATTERN})
    search: Search | None = Field(
        None,
        description="the agent's search (0: none); null or left out: the lab's default (the "
        "agent's search where it fits the decision budget)",
    )
    player: Player = "player"
    study: None = Field(None, description="null or left out (a study's game: StudyGameCreate)")


class StudyGameCreate(_Body):
    """A participant's next game of a study: the study sets library, instance, mode, seed,
    policy and search, so the body has ``study``, ``player`` and ``practice`` only (422 for
    any other field)."""

    study: str = Field(..., min_length=1, max_length=64, description="the study's id")
    player: Player = "player"
    practice: StrictBool = Field(
        False,
        description="the study's creator only: a practice game on the study's setup and agent, "
        "on a seed outside the study, not counted",
    )


def _game_kind(v: Any) -> str:
    return "StudyGameCreate" if isinstance(v, dict) and v.get("study") is not None else "GameCreate"


#: the tags of the bodies that are one of several models (:data:`GameBody`): pydantic puts
#: the tag in an error's ``loc``, which app/errors.py leaves out (``loc`` stays the field's)
BODY_TAGS = frozenset({"GameCreate", "StudyGameCreate"})

#: the body of ``POST /api/games``: a game of its own setup, or with ``study`` (not null) a
#: study's next game (``oneOf`` in the schema; each refuses the other's fields)
GameBody = Annotated[
    Annotated[GameCreate, Tag("GameCreate")] | Annotated[StudyGameCreate, Tag("StudyGameCreate")],
    Discriminator(_game_kind),
]


class MoveRequest(_Body):
    rotation: Int = Field(..., ge=0, le=3, description="0..3 (counter-clockwise quarter turns)")
    column: Int = Field(
        ..., ge=0, le=MAX_SIDE - 1, description="0..W-1, the column of the ore's left edge"
    )


class OreCreate(_Body):
    name: str = Field(
        ...,
        min_length=1,
        max_length=40,
        # in the schema only: the lab's own checks say which character is wrong
        json_schema_extra={"pattern": r"^[A-Za-z0-9 ._-]*[A-Za-z0-9_-][A-Za-z0-9 ._-]*$"},
        description="letters, digits, '-', '_', '.' and spaces; not only dots and spaces",
    )
    rows: list[Annotated[str, Field(min_length=1, max_length=20, pattern="^[01]+$")]] = Field(
        ...,
        min_length=1,
        max_length=20,
        description="rows of '0'/'1', all of one length, at most 20x20 (the user library's "
        "bin); at least one '1', and the 1s one 4-connected piece",
        json_schema_extra={"contains": {"pattern": "1"}},
    )
    kind: Literal["drawn", "photo"] = Field(
        "drawn",
        description="how the ore was made: 'drawn' on the /draw grid or read from a 'photo' "
        "(POST /api/ores/perceive); kept as the ore's kind in the library",
    )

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
        410: "your session or game was let go (evicted for room, or idle): the detail says why",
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
    seed: int | None = Field(
        description="seed of the ore stream (in a game: null until it ends when the server drew it)"
    )
    bin: list[str] = Field(description="L rows of W characters 0/1 (x = 0 is the top)")
    ore: OreOut | None = Field(description="the current ore (null when the episode is over)")
    next_ore: OreOut | None
    nfm: list[list[list[float]]] | None = Field(description="4 x L x W no-fit matrices")
    mask: list[bool] | None = Field(description="4W booleans, a = rotation * W + column")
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
    withheld: list[str] | None = Field(
        None,
        description="games only: the fields left out (null) until the game ends: the "
        "server's seed, the next ore in OP-1s, the agent's ore while its board is ahead",
    )


class SessionOut(BaseModel):
    id: str
    state: SessionState


class GameOut(BaseModel):
    id: str
    player: str
    done: bool
    human: SessionState
    agent: SessionState
