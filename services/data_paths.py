"""Where the scenario data is (`chicago/`, `fleetpy_example/`): one answer for every module.

In order: `$RIDEPOOL_DATA_DIR` when set (the Docker image sets it); else the `data/` folder of a
source checkout, beside the packages (an editable install, or running from the checkout); else the
copy a wheel installs under the environment's prefix (`share/ridepool/data`, pyproject.toml's
`data-files`), or under the user base for `pip install --user`. A folder counts when it holds
either scenario's folder. None found is a `DataNotFound` naming every place looked at.
"""

from __future__ import annotations

import os
import site
import sys
from pathlib import Path

ENV_VAR = "RIDEPOOL_DATA_DIR"
INSTALLED_PARTS = ("share", "ridepool", "data")
"""Where a wheel puts the data, relative to the installation's prefix."""
SCENARIO_FOLDERS = ("chicago", "fleetpy_example")


class DataNotFound(FileNotFoundError):
    """No data folder: neither `$RIDEPOOL_DATA_DIR` nor any default place holds the data."""


def data_dir_candidates() -> tuple[Path, ...]:
    """The default places, in the order they are tried (`$RIDEPOOL_DATA_DIR` aside)."""
    checkout = Path(__file__).resolve().parents[1] / "data"
    prefixes = [Path(sys.prefix), Path(site.getuserbase())]
    return (checkout, *(prefix.joinpath(*INSTALLED_PARTS) for prefix in prefixes))


def holds_data(folder: Path) -> bool:
    return any((folder / name).is_dir() for name in SCENARIO_FOLDERS)


def data_dir() -> Path:
    """The data folder (module docstring); `DataNotFound` when there is none."""
    root = os.environ.get(ENV_VAR)
    if root:
        if not holds_data(Path(root)):
            raise DataNotFound(
                f"{ENV_VAR}={root}: holds no {' or '.join(SCENARIO_FOLDERS)}/ folder; point it "
                "at the project's data/ folder (or unset it to use the default places)"
            )
        return Path(root)
    candidates = data_dir_candidates()
    for folder in candidates:
        if holds_data(folder):
            return folder
    looked = ", ".join(str(c) for c in candidates)
    raise DataNotFound(
        f"no scenario data folder (one holding {' or '.join(SCENARIO_FOLDERS)}/) in {looked}; "
        f"set {ENV_VAR} to the project's data/ folder, or install ridepool from its source "
        "checkout"
    )


def chicago_dir() -> Path:
    return data_dir() / "chicago"


__all__ = ["DataNotFound", "ENV_VAR", "chicago_dir", "data_dir", "data_dir_candidates"]
