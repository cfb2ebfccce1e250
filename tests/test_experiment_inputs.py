"""Bad input to the grid and report commands: one error line naming the option or file, exit
2, before anything is listed or drawn."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_experiments import stub_run

from simulator_client.experiments.grid import paper_grid
from simulator_client.experiments.runner import run_grid
from simulator_client.report.figures import make_report


def test_a_base_fleet_below_one_is_refused_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    from simulator_client.cli.main import main

    for words in (["experiment", "paper", "--quick", "--dry-run"], ["report", "somewhere"]):
        with pytest.raises(SystemExit) as stop:
            main([*words, "--base-fleet", "0"])
        assert stop.value.code == 2
        assert "--base-fleet: '0' must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # --dry-run too: before anything is listed
        main(["experiment", "paper", "--quick", "--dry-run", "--workers", "0"])
    assert stop.value.code == 2 and "--workers: '0' must be at least 1" in capsys.readouterr().err


def test_a_report_base_fleet_the_grid_does_not_have_is_refused(tmp_path: Path) -> None:
    specs = paper_grid(base_fleet=6, base_variants=[("none", None)], other_day_variants=[])
    run_grid(specs, tmp_path, in_process=True, run_fn=stub_run, say=lambda _m: None)
    fleets = sorted({s.fleet for s in specs})
    with pytest.raises(ValueError, match=r"--base-fleet 999: the grid's fleets are 5, 6, 7"):
        make_report(tmp_path, base_fleet=999)
    assert fleets == [5, 6, 7]


def test_a_malformed_kpis_json_is_one_error_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from simulator_client.cli.main import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "kpis.json").write_text('{"served": 3,\n')  # cut short
    assert main(["report", str(run), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"ridepool: error: {run / 'kpis.json'}: not valid JSON ("), err
    assert len(err.splitlines()) == 1
