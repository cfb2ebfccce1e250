"""Where the scenario data is found (`services.data_paths`), and that a wheel carries all of it."""

from __future__ import annotations

import glob
import tomllib
from pathlib import Path

import pytest

import services.data_paths as data_paths
from services.geo import default_geography
from simulator_client.cli.main import main as cli

ROOT = Path(__file__).resolve().parents[1]


def test_every_data_file_is_installed_by_a_wheel():
    """pyproject's `data-files` list every file of data/, each under share/ridepool/<its path>."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    installed: set[str] = set()
    for target, patterns in config["tool"]["setuptools"]["data-files"].items():
        for pattern in patterns:
            for path in glob.glob(pattern, root_dir=ROOT):
                if (ROOT / path).is_file():
                    installed.add(f"{target}/{Path(path).name}")
    wanted = {
        "share/ridepool/" + str(p.relative_to(ROOT))
        for p in (ROOT / "data").rglob("*")
        if p.is_file()
    }
    assert wanted, "no data files found"
    assert installed == wanted


def test_the_environment_variable_wins(tmp_path, monkeypatch):
    (tmp_path / "chicago").mkdir()
    monkeypatch.setenv(data_paths.ENV_VAR, str(tmp_path))
    assert data_paths.data_dir() == tmp_path


def test_a_variable_naming_no_data_folder_is_one_error_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(data_paths.ENV_VAR, str(tmp_path / "nowhere"))
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path / "cache"))
    assert cli(["scenario", "show"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"ridepool: error: RIDEPOOL_DATA_DIR={tmp_path / 'nowhere'}: holds no chicago or "
        "fleetpy_example/ folder; point it at the project's data/ folder (or unset it to use "
        "the default places)"
    ]


def test_the_first_default_place_holding_data_is_taken(tmp_path, monkeypatch):
    empty, checkout, installed = (tmp_path / n for n in ("empty", "checkout", "installed"))
    for folder in (empty, checkout / "fleetpy_example", installed / "chicago"):
        folder.mkdir(parents=True)
    monkeypatch.delenv(data_paths.ENV_VAR, raising=False)
    places = (empty, checkout, installed)
    monkeypatch.setattr(data_paths, "data_dir_candidates", lambda: places)
    assert data_paths.data_dir() == checkout
    monkeypatch.setattr(data_paths, "data_dir_candidates", lambda: (empty, installed))
    assert data_paths.data_dir() == installed


def test_no_data_anywhere_is_one_error_line_naming_the_variable(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(data_paths.ENV_VAR, raising=False)
    monkeypatch.setattr(data_paths, "data_dir_candidates", lambda: (tmp_path / "a", tmp_path))
    with pytest.raises(data_paths.DataNotFound, match="RIDEPOOL_DATA_DIR"):
        data_paths.data_dir()
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path / "cache"))
    assert cli(["scenario", "show", "--scenario", "fleetpy-example"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("ridepool: error: no scenario data folder")
    assert str(tmp_path / "a") in err[0] and "RIDEPOOL_DATA_DIR" in err[0]


def test_the_geography_follows_the_data_folder(tmp_path, monkeypatch):
    """The census tracts are read from $RIDEPOOL_DATA_DIR/chicago, not from the checkout."""
    (tmp_path / "chicago").mkdir()
    monkeypatch.setenv(data_paths.ENV_VAR, str(tmp_path))
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "chicago")):
        default_geography()
