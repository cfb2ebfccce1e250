"""What an output folder of `ridepool simulate` / `replay` is, for the commands that read one
(`report`, `view`): a run (kpis.json), the runs of `--seeds` (seed_<s>/ sub-folders), or not
one at all, said so that the user knows which folder to give instead."""

from __future__ import annotations

from pathlib import Path


def seed_runs(folder: Path) -> list[Path]:
    """The seed_<s>/ run folders that `simulate --seeds` wrote into `folder`, by seed."""
    runs = [p for p in Path(folder).glob("seed_*") if (p / "kpis.json").is_file()]
    return sorted(runs, key=lambda p: (len(p.name), p.name))


def not_a_run(folder: Path) -> str | None:
    """Why `folder` is not a run folder, naming what to give instead; None if it is one."""
    folder = Path(folder)
    if (folder / "kpis.json").is_file():
        return None
    if not folder.exists():
        return f"{folder}: no such folder"
    if not folder.is_dir():
        return f"{folder}: a file, not a run folder"
    runs = seed_runs(folder)
    if runs:
        return (
            f"{folder} holds the {len(runs)} runs of `simulate --seeds` ({runs[0].name} ... "
            f"{runs[-1].name}, summary in seeds.json): give one of them, e.g. {runs[0]}"
        )
    return None


__all__ = ["not_a_run", "seed_runs"]
