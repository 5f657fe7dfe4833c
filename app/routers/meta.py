"""Health, libraries, policies and what this lab offers."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ..deps import LabDep
from ..middleware import access_of

router = APIRouter(prefix="/api", tags=["lab"])


@router.get("/health")
def health() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/libraries")
def libraries(lab: LabDep) -> list[dict[str, Any]]:
    """Sample libraries and the user library (when it has ores), with ores and instances."""
    return lab.catalog.libraries_json()


@router.get("/policies")
def policies(lab: LabDep) -> list[dict[str, Any]]:
    """Allow-listed policies (with the modes they load in, or why they are unavailable) and
    the checkpoint files of the user folder."""
    return lab.catalog.policies_json()


@router.get("/lab")
def lab_info(lab: LabDep) -> dict[str, Any]:
    """Viser port, optional parts (perception, simulator), defaults and limits;
    ``perception_defaults`` are the cell and marker sizes a photo is read with when the
    request gives none (the /draw page starts from them); ``token`` says whether this lab
    asks for one."""
    s = lab.settings
    return lab.info() | {
        "perception_defaults": {"unit_mm": s.perceive_unit_mm, "marker_mm": s.perceive_marker_mm},
        "token": access_of(lab).token is not None,
    }
