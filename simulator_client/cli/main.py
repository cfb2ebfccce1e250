"""The `ridepool` command line."""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from services.cli_options import add_scenario_options, scenario_config, stderr_line
from services.runtime import tune_gc

EPILOG = """examples:
  ridepool scenario show                       summary of the default Chicago day
  ridepool scenario show --json                the same as one JSON object
  ridepool simulate --fleet 200 --out runs/a   a whole day embedded, no repositioning
  ridepool simulate --fleet 200 --repositioning sampling --forecast perfect --out runs/b

`ridepool COMMAND --help` shows a command's options, each with its default and unit.
`ridepool` alone prints this help (exit status 0). Exit status: 0 done, 1 a run or service
failed, 2 a usage or input error (one `ridepool: error:` line naming the option and value).
Environment variables (RIDEPOOL_*, an option given always wins): `ridepool env` lists them.
"""


def _zones_note(summary: dict) -> str:
    """How the zones came: read from the scenario's own files, or the set cover (proven optimal
    or not)."""
    if summary.get("zones_given"):
        return " (the scenario's own, read from its files)"
    return "" if summary["zones_optimal"] else " (not proven optimal)"


def cmd_scenario_show(args: argparse.Namespace) -> int:
    from services.scenario_build import build_scenario

    scenario = build_scenario(scenario_config(args), progress=None if args.json else stderr_line)
    s = scenario.summary
    if args.json:
        print(json.dumps(s, sort_keys=True))  # noqa: T201
        return 0
    lines = [
        f"scenario            {s['scenario']} ({s['source']})",
        f"nodes               {s['nodes']:,} ({s['access_nodes']:,} access)",
        f"edges               {s['edges']:,}",
        f"zones               {s['zones']}" + _zones_note(s),
        f"requests            {s['requests']:,} of {s['rows_read']:,} rows",
        f"calibration factor  {s['calibration_factor']:.3f}"
        + ("" if s["calibrated"] else " (given, not calibrated)"),
        "dropped rows        "
        + (", ".join(f"{k} {v:,}" for k, v in s["dropped"].items()) or "none"),
        "requests per hour   "
        + " ".join(f"{h:02d}:{n}" for h, n in enumerate(s["requests_per_hour"]) if n),
    ]
    for e in s["malformed_examples"][:5]:
        lines.append(f"  malformed line {e['line']}: {e['message']}")
    print("\n".join(lines))  # noqa: T201
    return 0


class OneLineParser(argparse.ArgumentParser):
    """A usage error is one line (`ridepool simulate: error: ...; see ...--help`), not argparse's
    usage block before it, as for every other input error; exit status 2. The commands' parsers
    are made by `add_subparsers`, which gives them this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="ridepool",
        description="Ride-pooling dispatch with predictive vehicle repositioning "
        "(Engelhardt, Mahmassani, Bogenberger).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--version", action=VersionAction, help="show the installed version and exit"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    scen = sub.add_parser("scenario", help="build or inspect a scenario")
    scen_sub = scen.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = scen_sub.add_parser(
        "show", help="build (or load from cache) a scenario and summarise it"
    )
    add_scenario_options(show)
    show.add_argument("--json", action="store_true", help="print one JSON object")
    show.set_defaults(func=cmd_scenario_show)

    from simulator_client.run.simulate import add_simulate_parser

    add_simulate_parser(sub)
    from dispatcher.api.cli import add_dispatcher_parser

    add_dispatcher_parser(sub)
    from repositioner.worker_cli import add_repositioner_parser

    add_repositioner_parser(sub)
    from simulator_client.replay.command import add_replay_parser

    add_replay_parser(sub)
    from simulator_client.up.command import add_down_parser, add_up_parser

    add_up_parser(sub)
    add_down_parser(sub)
    from simulator_client.cli.admin import add_admin_parsers

    add_admin_parsers(sub)
    from simulator_client.cli.experiment import add_experiment_parsers

    add_experiment_parsers(sub)
    from simulator_client.view.server import add_view_parser

    add_view_parser(sub)
    envp = sub.add_parser("env", help="list the environment variables ridepool reads (RIDEPOOL_*)")
    envp.set_defaults(func=cmd_env)
    help_when_bare(parser)
    return parser


def help_when_bare(parser: argparse.ArgumentParser) -> None:
    """`ridepool` or a command group (`ridepool scenario`, `tokens`, ...) without its
    sub-command prints that parser's help (exit status 0) instead of a usage error."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            action.required = False
            parser.set_defaults(func=functools.partial(_print_help, parser))
            for child in dict.fromkeys(action.choices.values()):
                help_when_bare(child)


def _print_help(parser: argparse.ArgumentParser, _args: argparse.Namespace) -> int:
    parser.print_help()
    return 0


class VersionAction(argparse.Action):
    """`--version`: prints `ridepool <version>` and exits 0; the version is read from the
    installed distribution only then (importlib.metadata is slow to import for every run)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *_args: object, **_kw: object) -> None:
        sys.stdout.write(f"ridepool {package_version()}\n")
        parser.exit()


def package_version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" from a bare
    checkout that was never installed."""
    import importlib.metadata

    try:
        return importlib.metadata.version("ridepool")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def cmd_env(_args: argparse.Namespace) -> int:
    from services.cache import cache_dir
    from services.data_paths import DataNotFound, data_dir
    from services.env_vars import ENVIRONMENT, listing
    from services.state.redis_url import redacted

    print(listing())  # noqa: T201
    print("\nIn use here:")  # noqa: T201
    try:
        data = str(data_dir())
    except DataNotFound as exc:
        data = f"none ({exc})"
    print(f"    data folder   {data}")  # noqa: T201
    print(f"    cache folder  {cache_dir()}")  # noqa: T201
    for v in ENVIRONMENT:
        if (value := os.environ.get(v.name)) is not None:
            shown = "***" if "TOKEN" in v.name else redacted(value) if "URL" in v.name else value
            print(f"    {v.name}={shown}")  # noqa: T201
    return 0


def one_line(exc: BaseException) -> str:
    """An error as one line: a settings model's validation errors as `--option=value: why`."""
    from pydantic import ValidationError

    if not isinstance(exc, ValidationError):
        return str(exc)
    from dispatcher.api.settings import DispatcherSettings

    settings = exc.title == DispatcherSettings.__name__  # RIDEPOOL_DISPATCHER_<FIELD> read too
    prefix = DispatcherSettings.model_config["env_prefix"]
    parts = []
    for err in exc.errors():
        field = "_".join(str(p) for p in err["loc"])
        name = "--" + field.replace("_", "-")
        variable = f"{prefix}{field.upper()}"
        if settings and os.environ.get(variable) == err.get("input"):
            name = variable  # the value came from the environment, not the command line
        parts.append(f"{name}={err.get('input')!r}: {err['msg']}")
    return "; ".join(parts)


PATH_ERRORS = {
    IsADirectoryError: "is a folder where a file was expected",
    NotADirectoryError: "a file stands where this path needs a folder",
    FileExistsError: "a file stands where a folder is to be made",
    PermissionError: "permission denied",
}
"""What an OSError on a path the user gave (an option, RIDEPOOL_DATA_DIR, RIDEPOOL_CACHE_DIR) says
in the error line, by its class."""


def path_error_line(exc: OSError) -> str | None:
    """The error line of an OSError on a named path (None: not one of `PATH_ERRORS`, or no
    path: a traceback is then the honest report)."""
    why = PATH_ERRORS.get(type(exc))
    if why is None or exc.filename is None:
        return None
    return f"ridepool: error: {exc.filename}: {why}"


def main(argv: Sequence[str] | None = None) -> int:
    tune_gc()  # every command: long runs of many short-lived objects (services/runtime.py)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:  # Ctrl-C: a command's cleanup ran on the way out; no traceback
        stderr_line("ridepool: interrupted")
        return 130
    except (ValueError, KeyError, FileNotFoundError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else one_line(exc)
        stderr_line(f"ridepool: error: {message}")
        return 2
    except OSError as exc:
        line = path_error_line(exc)
        if line is None:
            raise
        stderr_line(line)
        return 2


if __name__ == "__main__":
    sys.exit(main())
