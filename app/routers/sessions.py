"""Sessions: one env and one policy, stepped by the policy or by a person."""

from __future__ import annotations

from fastapi import APIRouter, Query, Response

from ..deps import AddressDep, ClientDep, LabDep, blocking, fast_json
from ..schemas import SessionCreate, SessionOut, StepRequest, error_responses
from ..sessions import Session

router = APIRouter(prefix="/api/sessions", tags=["sessions"])

NfmQuery = Query(True, description="include the 4xLxW no-fit matrices")


def _out(s: Session, nfm: bool = True, status_code: int = 200) -> Response:
    return fast_json({"id": s.id, "state": s.state(nfm=nfm)}, status_code)


@router.post(
    "",
    status_code=201,
    response_model=None,
    responses={201: {"model": SessionOut}} | error_responses(400, 404, 413, 422, 429),
)
async def create_session(
    body: SessionCreate, lab: LabDep, client: ClientDep, address: AddressDep
) -> Response:
    """Start a session: ``{"id", "state"}``."""

    # resolved and charged before the create queues: a refusal (413) never waits
    setup = lab.plan(body.library, body.instance, body.bin, body.mode, body.policy, body.search)

    def work() -> Response:
        s = lab.new_session(client, setup, body.seed, address)
        with s.lock:
            return _out(s, status_code=201)

    return await blocking(lab, work, bin_size=setup.size)


@router.get(
    "/{session_id}",
    response_model=None,
    responses={200: {"model": SessionOut}} | error_responses(404, 410, 422),
)
async def get_session(
    session_id: str, lab: LabDep, client: ClientDep, nfm: bool = NfmQuery
) -> Response:
    s: Session = lab.sessions.get(session_id, client, Session)

    def work() -> Response:
        with s.lock:
            return _out(s, nfm)

    return await blocking(lab, work, bin_size=s.bin, worker=s.worker)


@router.post(
    "/{session_id}/step",
    response_model=None,
    responses={200: {"model": SessionOut}} | error_responses(400, 404, 409, 410, 413, 422),
)
async def step_session(
    session_id: str, body: StepRequest, lab: LabDep, client: ClientDep, nfm: bool = NfmQuery
) -> Response:
    """``{}``: the policy plays its pending decision; ``{"action": a}``: a person plays ``a``.
    A forbidden action is refused with 409 and the board unchanged."""
    s: Session = lab.sessions.get(session_id, client, Session)

    def work() -> Response:
        with s.lock:
            s.step(body.action)
            return _out(s, nfm)

    return await blocking(lab, work, bin_size=s.bin, worker=s.worker)


@router.post(
    "/{session_id}/reset",
    response_model=None,
    responses={200: {"model": SessionOut}} | error_responses(400, 404, 410, 413, 422),
)
async def reset_session(
    session_id: str,
    lab: LabDep,
    client: ClientDep,
    seed: int | None = Query(None, ge=0, le=2**31 - 1),
) -> Response:
    s: Session = lab.sessions.get(session_id, client, Session)

    def work() -> Response:
        with s.lock:
            s.reset(seed)
            return _out(s)

    return await blocking(lab, work, bin_size=s.bin, worker=s.worker)


@router.delete("/{session_id}", status_code=204, responses=error_responses(400, 404, 410, 413, 422))
def delete_session(session_id: str, lab: LabDep, client: ClientDep) -> Response:
    lab.sessions.get(session_id, client, Session)
    lab.sessions.remove(session_id, client)
    return Response(status_code=204)
