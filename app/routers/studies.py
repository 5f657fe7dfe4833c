"""Studies: the same seeds for every participant against the same agent, one game per seed
(in the study's order, or counterbalanced: each participant's rotation of it), one
participant per client; the creator's practice games; the results (JSON and CSV) and the
study page."""

from __future__ import annotations

import secrets
from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator

from orepack.errors import OrepackError

from ..analysis_jobs import jobs_of
from ..catalog import HUMAN
from ..deps import ClientDep, LabDep, blocking, fast_json
from ..errors import Conflict, Forbidden, LabFull, NotFound, TooLarge, Unavailable
from ..middleware import client_owner
from ..results import curves, per_seed, result_rows, results_csv, summarize
from ..schemas import POLICY_PATTERN, Search, Seed, StudyGameCreate, error_responses
from ..sessions import Game
from ..studies import Studies
from .pages import STATIC_DIR

router = APIRouter(tags=["studies"])

MAX_SEEDS = 100
MAX_INSTRUCTIONS = 4000


class StudyCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(..., min_length=1, max_length=80)
    library: str = Field("library1", max_length=64, description="sample library or 'user'")
    instance: str | None = Field("S-5-1", max_length=64)
    mode: str = Field("op1s", pattern="^(op1s|op2s)$")
    seeds: list[Seed] = Field(
        ...,
        min_length=1,
        max_length=MAX_SEEDS,
        json_schema_extra={"uniqueItems": True},  # checked by _seeds, with its message
        description="the seeds, distinct, in the order played",
    )
    policy: str | None = Field(
        None,
        max_length=120,
        # in the schema only, as for sessions and games: the lab's own check names what is there
        json_schema_extra={"pattern": POLICY_PATTERN},
        description="null: the lab's default",
    )
    search: Search | None = Field(
        None,
        description="the agent's search (0: none); null or left out: the lab's default (the "
        "agent's search where it fits the decision budget), recorded with the study",
    )
    instructions: str = Field(
        "",
        max_length=MAX_INSTRUCTIONS,
        description="plain text shown to each participant before their first seed (blank "
        "lines separate paragraphs)",
    )
    counterbalance: StrictBool = Field(
        False,
        description="each participant plays the seeds in a rotation of their order (a cyclic "
        "Latin square: participant k starts at seed k mod n); the results still pair by seed",
    )

    @field_validator("instructions")
    @classmethod
    def _instructions(cls, v: str) -> str:
        lines = [line.rstrip() for line in v.replace("\r\n", "\n").split("\n")]
        if not all(line.isprintable() for line in lines):
            raise ValueError("instructions must be printable text (new lines are fine)")
        return "\n".join(lines).strip("\n")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        v = " ".join(v.split())
        if not v or not v.isprintable():
            raise ValueError("study name must be printable and not blank")
        return v

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v: list[int]) -> list[int]:
        if len(set(v)) != len(v):
            raise ValueError("seeds must be distinct (one game per seed)")
        return v


def _studies(lab: Any) -> Studies:
    if lab.studies is None:
        raise Unavailable("the database is not open")
    return lab.studies


def _operator(request: Request) -> bool:
    return bool(request.scope.get("state", {}).get("token_bearer"))


@router.post(
    "/api/studies",
    status_code=201,
    response_model=None,
    responses=error_responses(400, 404, 413, 422),
)
async def create_study(body: StudyCreate, lab: LabDep, client: ClientDep) -> Response:
    """A study on a fixed setup and seeds: ``201 {"id", "name", ...}``; share
    ``/study/{id}``. Only this client may delete it."""
    st = _studies(lab)
    lib, iid, size = lab.resolve(body.library, body.instance, None)
    policy = body.policy or lab.default_policy(body.mode)
    if policy == HUMAN:
        raise OrepackError("the agent of a study needs a policy, not 'human'")
    search = lab.default_search(policy, body.mode, size) if body.search is None else body.search

    def work() -> Response:
        lab.catalog.make(policy, lib, body.mode, size, search, iid)  # refuses what cannot play
        s = st.create_study(
            body.name,
            client_owner(client),
            lib.name,
            iid,
            body.mode,
            list(body.seeds),
            policy,
            search,
            body.instructions,
            body.counterbalance,
        )
        return fast_json(s.to_json(client_owner(client)) | {"url": f"/study/{s.id}"}, 201)

    return await blocking(lab, work, bin_size=size)


@router.get("/api/studies", responses=error_responses(422, 503))
def my_studies(lab: LabDep, client: ClientDep) -> list[dict[str, Any]]:
    """The studies this client created."""
    me = client_owner(client)
    return [s.to_json(me) for s in _studies(lab).studies_of(me)]


@router.get("/api/studies/{study_id}", responses=error_responses(404, 422, 503))
def get_study(study_id: str, lab: LabDep, client: ClientDep, request: Request) -> dict[str, Any]:
    """A study (anyone with its id): its setup and instructions, its participants and how
    far each got, and ``me``: this client's participant (``player``, ``done``, ``lost``,
    ``total``, ``complete``, ``next``, and ``code`` once complete), null until it joins.
    The seeds, each participant's order and completion code to its creator only."""
    st = _studies(lab)
    s = st.study(study_id)
    owner = client_owner(client)
    d = s.to_json(owner, _operator(request))
    full = d["seeds"] is not None  # its creator or the operator
    parts = []
    for p in st.participants(study_id):
        row = {"player": p["player"], "done": p["done"]}
        if full:
            complete = p["done"] + p["lost"] >= len(s.seeds)
            row |= {
                "lost": p["lost"],
                "order": s.order(p["rotation"]),
                "complete": complete,
                "code": p["code"] if complete else None,
            }
        parts.append(row)
    me, p = None, st.participant_of(s.id, owner)
    if p is not None:
        me = {"player": p["player"]} | st.standing(s, p["player"])
        me["code"] = p["code"] if me["complete"] else None
    return d | {"participants": parts, "me": me, "url": f"/study/{s.id}"}


@router.delete(
    "/api/studies/{study_id}", status_code=204, responses=error_responses(403, 404, 422, 503)
)
def delete_study(study_id: str, lab: LabDep, client: ClientDep, request: Request) -> Response:
    """Delete a study (its creator only, or the operator with the token; 403 for anyone
    else). Its games stay on the leaderboard."""
    _studies(lab).delete_study(study_id, client_owner(client), _operator(request))
    return Response(status_code=204)


def _results(
    lab: Any, study_id: str, client: str, request: Request
) -> tuple[Any, list[dict[str, Any]], list[dict], bool]:
    """The study, its records, its rows and whether this client may see the seeds (its
    creator, the operator); for anyone else the rows' ``seed`` is null. Each row's ``open``:
    whether this client may open that game's replay (as ``may_see`` decides: the creator,
    the operator, and on the seeds this client's participant has finished)."""
    st = _studies(lab)
    s = st.study(study_id)
    recs = st.study_records(study_id)
    rows = result_rows(recs, st.accuracies([r["id"] for r in recs]))
    owner = client_owner(client)
    seen = s.to_json(owner, _operator(request))["seeds"] is not None
    mine = st.participant_of(s.id, owner)
    played = st.finished_seeds(s.id, mine["player"]) if mine else set()
    rows = [r | {"open": seen or r["seed_index"] in played} for r in rows]
    if not seen:
        rows = [r | {"seed": None} for r in rows]
    return s, recs, rows, seen


@router.get("/api/studies/{study_id}/results", responses=error_responses(404, 422, 503))
async def study_results(
    study_id: str, lab: LabDep, client: ClientDep, request: Request
) -> Response:
    """One row per finished game and the summary, per participant and pooled (docs/lab.md,
    *Results*); the games not analysed yet are queued for analysis (their ``accuracy`` is
    null until then)."""
    s, recs, rows, seen = _results(lab, study_id, client, request)
    jobs = jobs_of(lab)
    pending = 0
    for r, row in zip(recs, rows, strict=True):
        if row["accuracy"] is None:
            pending += 1
            try:
                jobs.submit(r)
            except (LabFull, TooLarge):
                pass
    players = list(dict.fromkeys(r["player"] for r in rows))
    body = {
        "study": s.to_json(client_owner(client), _operator(request)),
        "rows": rows,
        "summary": {
            "pooled": summarize(rows),
            "participants": [
                {"player": p} | summarize([r for r in rows if r["player"] == p]) for p in players
            ],
        },
        "curves": curves(recs),
        "per_seed": [p | ({} if seen else {"seed": None}) for p in per_seed(rows, s.seeds)],
        "analysis_pending": pending,
    }
    return fast_json(body)


@router.get(
    "/api/studies/{study_id}/results.csv",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}}} | error_responses(404, 422, 503),
)
def study_results_csv(study_id: str, lab: LabDep, client: ClientDep, request: Request) -> Response:
    """The rows of the results as CSV (``game, player, seed_index, seed, human_pd,
    agent_pd, difference, moves, seconds_per_move, accuracy``; ``seed`` empty but for the
    study's creator)."""
    s, _, rows, _ = _results(lab, study_id, client, request)
    return Response(
        results_csv(rows),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="study-{s.id}.csv"'},
    )


async def create_study_game(
    body: StudyGameCreate, lab: Any, client: str, address: str | None = None
) -> Response:
    """``POST /api/games {"study", "player"}``: the participant's next seed of the study
    (201), or its unfinished game on that seed while the lab holds it (200). One participant
    per client: another name from the same client is refused with 409 naming the first, as
    is a name another client plays under; 409 after the last seed; 403 for the study's
    creator, who knows the seeds. An unfinished game the lab lost (a restart, an eviction)
    is not dealt again: the next seed comes. With ``practice: true`` the creator's practice
    game (201): the study's setup and agent on a seed outside the study, not counted. Any
    other field is refused (422) by :class:`StudyGameCreate`: the study sets the game."""
    st = _studies(lab)
    s = st.study(body.study)
    size = lab.resolve(s.library, s.instance, None)[2]
    me = client_owner(client)
    if body.practice:
        return await _practice_game(body, s, lab, client, address, size)

    def work() -> Response:
        with st.claim_lock(s.id, me):
            part = st.join(s, body.player, me)
            pos, open_games = st.progress(s.id, body.player)
            order = s.order(part["rotation"])
            for gid in open_games:
                try:
                    g = lab.sessions.get(gid, client, Game)
                except NotFound:
                    continue
                info = _study_info(s, order[pos], pos)
                with g.lock:
                    return fast_json(g.state() | {"study": info}, 200)
            if open_games:  # none held: lost unfinished, its seed is not dealt again
                st.mark_lost(open_games)
                pos, _ = st.progress(s.id, body.player)
            if pos >= len(s.seeds):
                raise Conflict(
                    f"{body.player!r} has played all {len(s.seeds)} seeds of study {s.name!r}"
                )
            idx = order[pos]
            # the experimenter's seed stays hidden: the stream follows from it
            g = lab.new_game(client, body.player, _setup(lab, s), s.seeds[idx], address, False)
            g.study = s.id
            st.add_study_game(s.id, body.player, idx, g.id, pos)
            if g.recorded:  # over at its start: recorded before it was tied to the study
                st.set_study(g.id, s.id)
            info = _study_info(s, idx, pos) | {"lost": bool(open_games)}
            with g.lock:
                return fast_json(g.state() | {"study": info}, 201)

    return await blocking(lab, work, bin_size=size)


def _setup(lab: Any, s: Any) -> Any:
    """The planned (resolved and charged) game setup of study ``s``."""
    return lab.plan(s.library, s.instance, None, s.mode, s.policy, s.search, game=True)


def _study_info(s: Any, seed_index: int, position: int) -> dict[str, Any]:
    """The ``study`` of a study game's JSON: ``seed_index`` the seed's index in the study,
    ``position`` its place in the participant's order, ``seeds`` how many."""
    return {
        "id": s.id,
        "name": s.name,
        "seed_index": seed_index,
        "position": position,
        "seeds": len(s.seeds),
        "practice": False,
    }


async def _practice_game(
    body: StudyGameCreate, s: Any, lab: Any, client: str, address: str | None, size: Any
) -> Response:
    """The creator's practice game: the study's setup and agent on a seed drawn outside its
    seeds (so no participant's ores show on the leaderboard); an ordinary game, not tied to
    the study.

    Raises:
        Forbidden: anyone but the study's creator."""
    if client_owner(client) != s.owner:
        raise Forbidden("only the study's creator may open a practice game of it")
    seed = secrets.randbelow(2**31)
    while seed in s.seeds:
        seed = secrets.randbelow(2**31)

    def work() -> Response:
        g = lab.new_game(client, body.player, _setup(lab, s), seed, address)
        info = {"id": s.id, "name": s.name, "practice": True, "seeds": len(s.seeds)}
        with g.lock:
            return fast_json(g.state() | {"study": info}, 201)

    return await blocking(lab, work, bin_size=size)


@router.get("/study/{study_id}", include_in_schema=False)
def study_page(study_id: str) -> FileResponse:
    return FileResponse(
        STATIC_DIR / "study.html", media_type="text/html", headers={"Cache-Control": "no-cache"}
    )


__all__ = ["router", "create_study_game", "StudyCreate"]
