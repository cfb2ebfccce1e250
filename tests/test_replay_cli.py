"""`ridepool replay`'s checks before it starts (a replay uses up its run, so fail first)."""

from __future__ import annotations

from pathlib import Path

import pytest

from simulator_client.cli.main import main


def test_an_out_that_cannot_take_the_outputs_is_refused_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "kpis"
    blocker.write_text("a file, not a folder")
    # no dispatcher listens there: the --out check must come before any call
    argv = ["replay", "--dispatcher", "http://127.0.0.1:9", "--fleet", "3", "--out"]
    assert main([*argv, str(blocker)]) == 2
    assert f"--out {blocker}: exists and is not a folder" in capsys.readouterr().err
    assert main([*argv, str(blocker / "below")]) == 2
    assert "cannot make the folder" in capsys.readouterr().err
