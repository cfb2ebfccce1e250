"""Repositioning algorithms by name: `make_repositioner("hor", mu=0.2)`."""

from __future__ import annotations

import dataclasses
from typing import Any

from repositioner.base import Repositioner

REPOSITIONER_NAMES = ("none", "react", "qt", "hor", "sampling")


def make_repositioner(name: str, **params: Any) -> Repositioner:
    """The repositioner called `name` with keyword options `params`.

    ValueError for an unknown name (listing the valid ones) or an unknown option of "none",
    "react", "qt", "hor" or "sampling" (listing theirs)."""
    key = name.strip().lower()
    from repositioner import simple

    classes: dict[str, type] = {
        "none": simple.NoRepositioning,
        "react": simple.React,
        "qt": simple.QT,
        "hor": simple.Hor,
    }
    if key == "sampling":
        # imported here: the sampling engine is heavier and lives in its own modules
        from repositioner.sampling import SamplingRepositioner

        classes["sampling"] = SamplingRepositioner
    if key not in classes:
        raise ValueError(
            f"unknown repositioner {name!r}; valid names: {', '.join(REPOSITIONER_NAMES)}"
        )
    cls = classes[key]
    options = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(params) - set(options))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(unknown)} for repositioner {key!r}; "
            f"valid options: {', '.join(options) or '(none)'}"
        )
    return cls(**params)  # type: ignore[no-any-return]
