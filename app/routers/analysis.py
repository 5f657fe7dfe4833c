"""The analysis of a finished game (``GET /api/games/{id}/analysis``), another placement of
one of its moves graded (``.../analysis/moves/{move}/retry``) and its replay page."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Request, Response
from fastapi.responses import FileResponse

from ..analysis_jobs import jobs_of
from ..deps import ClientDep, LabDep, fast_json
from ..errors import Conflict, Forbidden, NotFound, Unavailable
from ..middleware import client_owner
from ..schemas import MoveRequest, error_responses
from ..sessions import Game
from .pages import STATIC_DIR
from .studies import _operator

router = APIRouter(tags=["analysis"])


def game_json(rec: dict[str, Any]) -> dict[str, Any]:
    """A game record as the API shows it (no owner, no library file)."""
    keys = (
        "id",
        "study",
        "player",
        "library",
        "instance",
        "bin",
        "mode",
        "policy",
        "search",
        "seed",
        "human_pd",
        "agent_pd",
        "human",
        "agent",
        "seconds",
        "finished_at",
    )
    return {k: rec[k] for k in keys}


def analysis_view(lab: Any, rec: dict[str, Any], start: bool = True) -> tuple[int, dict]:
    """``(status code, body)`` of a game's analysis: 200 with ``status: "done"`` from the
    cache, else 202 with ``status: "running"`` and its progress (started when ``start``),
    or 200 with ``status: "failed"`` and the reason."""
    done = lab.studies.analysis(rec["id"])
    body: dict[str, Any] = {"game": game_json(rec)}
    total = len(rec["human"]["placements"])
    if done is not None:
        return 200, body | done | {
            "status": "done",
            "progress": {"done": total, "total": total, "queued": 0},
        }
    jobs = jobs_of(lab)
    job = jobs.job(rec["id"])
    if job is None and start:
        job = jobs.submit(rec)
    if job is not None and job.status == "failed":
        return 200, body | {"status": "failed", "error": job.error, "moves": [], "accuracy": None}
    return 202, body | {
        "status": "running",
        "progress": {
            "done": job.done if job else 0,
            "total": total,
            "queued": jobs.position(rec["id"]) if job else 0,
        },
        "moves": list(job.moves) if job else [],
        "accuracy": None,
    }


@router.get(
    "/api/games/{game_id}/analysis",
    response_model=None,
    responses={200: {"description": "done (or failed)"}, 202: {"description": "running"}}
    | error_responses(403, 404, 409, 413, 422, 429, 503),
)
async def game_analysis(game_id: str, lab: LabDep, client: ClientDep, request: Request) -> Response:
    """The move-by-move analysis of a finished game by the agent's rollout search
    (docs/lab.md, *Analysis*): started on the first request, in the background;
    ``status`` is ``"running"`` (HTTP 202, with ``progress`` and the moves analysed so far)
    until ``"done"`` (200, cached in the database). Any finished game, against any policy;
    409 for the caller's own game still in progress."""
    code, body = analysis_view(lab, _visible_record(game_id, lab, client, request))
    return fast_json(body, code)


@router.get(
    "/api/games/{game_id}/analysis/moves/{move}",
    response_model=None,
    responses=error_responses(403, 404, 409, 422, 429, 503),
)
async def move_state(
    game_id: str,
    move: Annotated[int, Path(ge=0, le=2**31 - 1)],
    lab: LabDep,
    client: ClientDep,
    request: Request,
) -> Response:
    """The state before the player's move ``move`` (0-based) of a finished game: the bin,
    the ore, the mask and every landing row, to try another placement there
    (docs/lab.md, *Retry a move*)."""
    rec = _visible_record(game_id, lab, client, request)
    return fast_json(await jobs_of(lab).move_state(rec, move))


@router.post(
    "/api/games/{game_id}/analysis/moves/{move}/retry",
    response_model=None,
    responses=error_responses(400, 403, 404, 409, 413, 422, 429, 503),
)
async def retry_move(
    game_id: str,
    move: Annotated[int, Path(ge=0, le=2**31 - 1)],
    body: MoveRequest,
    lab: LabDep,
    client: ClientDep,
    request: Request,
) -> Response:
    """Another placement of move ``move``'s ore on the same state, graded by the search as
    the analysis grades the move played (the same futures): its ``loss``, ``grade`` and
    ``gain`` over the placement played (docs/lab.md, *Retry a move*); 409 where the ore
    does not fit."""
    rec = _visible_record(game_id, lab, client, request)
    return fast_json(await jobs_of(lab).retry(rec, move, body.rotation, body.column))


def _visible_record(game_id: str, lab: Any, client: str, request: Request) -> dict[str, Any]:
    """The record of a finished game this client may see.

    Raises:
        Unavailable, Conflict (the client's own game in progress), NotFound, Forbidden."""
    if lab.studies is None:
        raise Unavailable("the database is not open")
    rec = lab.studies.game(game_id)
    if rec is None:
        if lab.sessions.holds(game_id, client, Game):  # this client's game, not over yet
            raise Conflict(
                f"game {game_id!r} is still in progress: its analysis opens once it is over"
            )
        raise NotFound(
            f"no finished game {game_id!r} with its moves (a game is analysed once it is over; "
            "games finished before the lab kept moves cannot be)"
        )
    if not lab.studies.may_see(rec, client_owner(client), _operator(request)):
        raise Forbidden(
            "this game belongs to a study: its moves open to the study's creator and to the "
            "participants who have played that seed themselves"
        )
    return rec


@router.get("/replay/{game_id}", include_in_schema=False)
def replay_page(game_id: str) -> FileResponse:
    return FileResponse(
        STATIC_DIR / "replay.html", media_type="text/html", headers={"Cache-Control": "no-cache"}
    )
