"""Wire model of `GET /run` (apart from `models.py`, which another branch reshapes)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class RunPublic(BaseModel):
    run: str = Field(description="The run's name (its keys are under ridepool:<run>).")
    settings: dict[str, str] = Field(
        description="Each setting a process of the run claimed (slice and intervals in "
        "seconds, scenario, seed, assignment, repositioning, forecast), as strings."
    )
