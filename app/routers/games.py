"""Human versus agent games and the leaderboard."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from fastapi import APIRouter, Query, Response

from ..deps import AddressDep, ClientDep, LabDep, blocking, fast_json
from ..errors import Unavailable
from ..schemas import GameBody, GameOut, MoveRequest, StudyGameCreate, error_responses
from ..sessions import Game

router = APIRouter(prefix="/api", tags=["games"])


@router.post(
    "/games",
    status_code=201,
    response_model=None,
    responses={201: {"model": GameOut}} | error_responses(400, 403, 404, 409, 413, 422, 429),
)
async def create_game(
    body: GameBody, lab: LabDep, client: ClientDep, address: AddressDep
) -> Response:
    """Both boards start on the same ore stream (same seed): ``{"id", "human", "agent"}``.
    With ``study`` (``{"study", "player", "practice"}``, nothing else): the participant's next
    seed of that study, or its creator's practice game (routers/studies.py; 403 for the
    creator's own counted game or another's practice)."""
    if isinstance(body, StudyGameCreate):
        from .studies import create_study_game

        return await create_study_game(body, lab, client, address)

    # resolved and charged before the create queues: a refusal (413) never waits
    setup = lab.plan(body.library, body.instance, None, body.mode, body.policy, body.search, True)

    def work() -> Response:
        g = lab.new_game(client, body.player, setup, body.seed, address)
        with g.lock:
            return fast_json(g.state(), 201)

    return await blocking(lab, work, bin_size=setup.size)


@router.get(
    "/games/{game_id}",
    response_model=None,
    responses={200: {"model": GameOut}} | error_responses(404, 410, 422),
)
async def get_game(game_id: str, lab: LabDep, client: ClientDep) -> Response:
    g: Game = lab.sessions.get(game_id, client, Game)

    def work() -> Response:
        with g.lock:
            return fast_json(g.state())

    return await blocking(lab, work, bin_size=g.human.bin, worker=g.worker)


@router.post(
    "/games/{game_id}/move",
    response_model=None,
    responses={200: {"model": GameOut}} | error_responses(400, 404, 409, 410, 413, 422),
)
async def move(game_id: str, body: MoveRequest, lab: LabDep, client: ClientDep) -> Response:
    """The human's move (409 with the board unchanged when the mask forbids it), then the
    agent's; a finished game goes to the leaderboard."""
    g: Game = lab.sessions.get(game_id, client, Game)

    def work() -> Response:
        with g.lock:
            g.move(body.rotation, body.column)
            lab.record_if_finished(g)
            return fast_json(g.state())

    return await blocking(lab, work, bin_size=g.human.bin, worker=g.worker)


@router.get("/leaderboard", responses=error_responses(422, 503))
def leaderboard(
    lab: LabDep,
    limit: int = Query(50, ge=1, le=500),
    library: str | None = Query(None, max_length=64),
    instance: str | None = Query(None, max_length=64),
) -> list[dict[str, Any]]:
    """Finished games, best human PD first: ``player``, ``human_pd``, ``agent_pd`` and the
    setting they played."""
    if lab.leaderboard is None:
        raise Unavailable("the leaderboard is not open")
    rows = [asdict(r) for r in lab.leaderboard.top(limit, library, instance)]
    # a study game's seed stays off the board: its ores are the study's (routers/studies.py)
    hidden = lab.studies.study_game_ids([r["id"] for r in rows]) if lab.studies else set()
    return [r | {"seed": None, "study_game": True} if r["id"] in hidden else r for r in rows]
