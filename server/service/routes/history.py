"""``GET /api/history`` and ``GET /api/gliders/{id}/history``: the change history (append-only)."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from server.service.history import ChangeRecord
from server.service.routes.deps import HistoryDep

router = APIRouter(tags=["history"])

SinceSeq = Annotated[int, Query(ge=0, description="only records after this seq")]
Limit = Annotated[int | None, Query(ge=1, le=10_000, description="at most the last N records")]


@router.get("/api/history", summary="every accepted change, oldest first")
def all_history(history: HistoryDep, since_seq: SinceSeq = 0, limit: Limit = None) -> list[ChangeRecord]:
    return history.records(since_seq=since_seq, limit=limit)


@router.get("/api/gliders/{glider}/history", summary="one glider's accepted changes, oldest first")
def glider_history(
    glider: str, history: HistoryDep, since_seq: SinceSeq = 0, limit: Limit = None
) -> list[ChangeRecord]:
    return history.records(glider=glider, since_seq=since_seq, limit=limit)
