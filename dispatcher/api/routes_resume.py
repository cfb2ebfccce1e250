"""`GET /clock/answers`: the stored answers of past batches, for a replay client that resumes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from dispatcher.api.deps import CoreDep, WireDep
from dispatcher.api.models import ClockAnswerPublic, _Out

router = APIRouter(tags=["clock"])

MAX_ANSWERS = 1000


class StoredAnswers(_Out):
    answers: list[ClockAnswerPublic]
    """One per batch from `first_batch` on, each as a `POST /clock` of that batch alone
    answered it; they stop before the first batch not committed (or whose tick is not
    applied yet), so fewer may come back than asked for."""


@router.get("/clock/answers")
def stored_answers(
    core: CoreDep,
    wire: WireDep,
    first_batch: Annotated[
        int, Query(ge=0, lt=2**31, description="The first batch k (at start + 60 k s) wanted.")
    ] = 0,
    count: Annotated[
        int, Query(ge=1, le=MAX_ANSWERS, description="At most this many answers (1-1000).")
    ] = MAX_ANSWERS,
) -> StoredAnswers:
    """Replay mode: the answers of batches `first_batch` .. `first_batch + count - 1` as stored
    with them (`ridepool replay --resume` rebuilds its world from them); live mode 409."""
    core.store.check_run()
    found = core.stored_answers(first_batch, first_batch + count - 1)
    return StoredAnswers(answers=[wire.clock_answer(a) for a in found])
