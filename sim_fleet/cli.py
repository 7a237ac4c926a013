"""``sim-fleet``: simulated scouts (``run``), a team exploring (``explore``), the acceptance benchmarks
(``bench``), the demo (``demo``), the paper's experiments (``experiment``)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from schemas.settings_cli import Flag, add_settings_arguments, settings_from_args
from sim_fleet.control.state import STATE_ESTIMATES
from sim_fleet.sensors.presets import SENSOR_PRESETS
from sim_fleet.settings import BENCH_SECTIONS, SimSettings

FLAGS: dict[str, Flag] = {
    "terrain": Flag(metavar="KIND[:ARG]"),
    "route": Flag(metavar="ROUTE"),
    "connect": Flag(metavar="ENDPOINT"),
    "listen": Flag(metavar="ENDPOINT"),
    "http": Flag(metavar="HOST:PORT"),
    "zenoh_password_file": Flag(metavar="FILE"),
    "tls_cert": Flag(metavar="PEM"),
    "tls_key": Flag(metavar="PEM"),
    "tls_ca": Flag(metavar="PEM"),
    "field": Flag(metavar="XMIN,YMIN,XMAX,YMAX"),
    "server_url": Flag(metavar="URL"),
}
"""The flags' metavars (the rest, old names of renamed fields included, is generated from
:class:`~sim_fleet.settings.SimSettings`)."""
EXPLORE_ONLY = ("field", "speedup", "block_m", "server_url")
"""Settings of the exploring subcommands (``explore``; ``demo`` all but ``server_url``)."""
NOT_FOR: dict[str, tuple[str, ...]] = {
    "run": ("http", "listen", *EXPLORE_ONLY), "demo": ("route", "publish", "server_url"),
    "explore": ("http", "listen", "route"),
}
"""Settings a subcommand has no use for (the demo runs its own server and routes and always publishes;
exploring scouts get their routes from the server)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-fleet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run N simulated scouts and map what they feel")
    add_settings_arguments(run, SimSettings, FLAGS, exclude=NOT_FOR["run"])
    run.add_argument("--out", type=Path, help="output folder (default runs/<time>)")
    run.add_argument("--record", type=Path, help="also write each scout's ProprioFrames log here")
    run.add_argument("--patch", action="append", default=[],
                     help="low-friction patch xmin,ymin,xmax,ymax[,mu] (repeatable)")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")

    bench = sub.add_parser("bench", help="measure the simulated-scout acceptance figures")
    bench.add_argument("--quick", action="store_true", help="a short subset (minutes instead of tens)")
    bench.add_argument("--only", action="append", choices=BENCH_SECTIONS,
                       help="run only these sections (repeatable)")
    bench.add_argument("--state-estimate", choices=STATE_ESTIMATES,
                       default=SimSettings.model_fields["state_estimate"].default,
                       help="base state of the walking, fleet and estimation runs (default: as sim-fleet run)")
    bench.add_argument("--sensors", choices=tuple(SENSOR_PRESETS), default=SimSettings.model_fields["sensors"].default,
                       help="sensor preset of the walking and fleet runs (default: as sim-fleet run)")
    bench.add_argument("--out", type=Path, default=Path("runs/bench"), help="where runs and bench.json go")

    _add_explore_parser(sub)
    _add_demo_parser(sub)
    add_experiment_parser(sub)
    return parser


def _add_explore_parser(sub: Any) -> None:
    explore = sub.add_parser("explore", help="N scouts explore a field on the fusion server's tasks")
    add_settings_arguments(explore, SimSettings, FLAGS, exclude=NOT_FOR["explore"])
    explore.add_argument("--out", type=Path, help="output folder (default runs/explore-<time>)")
    explore.add_argument("--no-progress", action="store_true", help="no progress bars")


def _add_demo_parser(sub: Any) -> None:
    demo = sub.add_parser("demo", help="fusion server + router + scouts exploring the lunar field (the team "
                                       "mission), then the route table; dashboard on :8000 until Ctrl-C")
    add_settings_arguments(demo, SimSettings, FLAGS, exclude=NOT_FOR["demo"])
    demo.add_argument("--exit-when-done", action="store_true",
                      help="stop the server and exit after the route table (tests, scripts)")
    demo.add_argument("--keep-serving", action="store_true",
                      help="(the default now; kept so old command lines parse)")
    demo.add_argument("--out", type=Path, help="output folder (default runs/demo-<time>)")
    demo.add_argument("--secure", action="store_true",
                      help="lock the run: a per-run auth file (Zenoh users, REST token) in the output folder, "
                           "password authentication and access control on the server's router")


def add_experiment_parser(sub: Any) -> None:
    """``sim-fleet experiment NAME [--quick] [--seeds N] [--jobs N] [--state-estimate ekf|truth] --out DIR``."""
    from sim_fleet.experiments.registry import CHOICES

    exp = sub.add_parser("experiment", help="run one of the paper's experiments (or all), resumable")
    exp.add_argument("name", choices=CHOICES, help="ramps | slopes | lunar-routes | drift | transfer | all")
    exp.add_argument("--quick", action="store_true", help="the same design at CI size (minutes)")
    exp.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # the test suite's size
    exp.add_argument("--seeds", type=int, help="terrain seeds, or runs per angle (default: the design's)")
    exp.add_argument("--jobs", type=int, default=2, help="scout processes at once (default 2)")
    exp.add_argument("--state-estimate", choices=STATE_ESTIMATES,
                     default=SimSettings.model_fields["state_estimate"].default,
                     help="base state of every scout (default: the onboard estimator)")
    exp.add_argument("--no-progress", action="store_true", help="no progress bars")
    exp.add_argument("--mapping-dir", type=Path,
                     help="transfer: the team's map from this sim-fleet explore (or run) folder, not fixed routes")
    exp.add_argument("--report-only", action="store_true",
                     help="run nothing: the results and report of the runs already in DIR")
    exp.add_argument("--out", type=Path, required=True, help="output folder (runs already in it are reused)")


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run the experiment; exit 1 when a run failed (its error is printed, the others are reported)."""
    from sim_fleet.experiments.options import ExperimentOptions, Size
    from sim_fleet.experiments.registry import run_experiment

    size: Size = "tiny" if args.tiny else ("quick" if args.quick else "full")
    opts = ExperimentOptions(out=args.out, size=size, seeds=args.seeds, jobs=args.jobs,
                             state_estimate=args.state_estimate, progress=not args.no_progress,
                             run_missing=not args.report_only, mapping_dir=args.mapping_dir)
    done = run_experiment(args.name, opts)
    failed = {name: doc["failed_runs"] for name, doc in done.items() if doc["failed_runs"] and not args.report_only}
    for name, doc in done.items():
        where = opts.out if args.name != "all" else opts.out / name
        print(f"{name}: {len(doc['runs'])} runs ({len(doc['ran_now'])} now, {len(doc['resumed'])} resumed), "
              f"report {where / 'report.md'}")
    if failed:
        print(f"failed runs: {failed}", file=sys.stderr)
    return 1 if failed else 0


def _settings(args: argparse.Namespace) -> SimSettings:
    return settings_from_args(SimSettings, args)


def _parse_patch(text: str) -> Any:
    from sim_fleet.terrains.base import FrictionPatch

    parts = [float(v) for v in text.split(",")]
    if len(parts) not in (4, 5):
        raise argparse.ArgumentTypeError(f"--patch {text!r}: xmin,ymin,xmax,ymax[,mu]")
    return FrictionPatch(*parts)


def cmd_run(args: argparse.Namespace) -> int:
    from sim_fleet.fleet.job import ScoutJob
    from sim_fleet.fleet.pool import run_fleet, write_summary
    from sim_fleet.report import print_run_table
    from sim_fleet.terrains.friction import field_params
    from sim_fleet.terrains.registry import make_terrain

    settings = _settings(args)
    out = args.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    patches = tuple(_parse_patch(p) for p in args.patch)
    terrain = make_terrain(settings.terrain, patches=patches, friction_field=field_params(settings.friction_field))
    terrain.export_truth(out)
    jobs = []
    for i in range(settings.scouts):
        route_name = settings.route[i % len(settings.route)]
        jobs.append(ScoutJob(
            **settings.scout_job_fields(i), route=terrain.route(route_name), route_name=route_name,
            patches=patches, out_dir=str(out), record_dir=str(args.record) if args.record else None,
        ))
    summaries = run_fleet(jobs, progress=not args.no_progress)
    path = write_summary(out, summaries, {"settings": settings.model_dump(), "terrain": settings.terrain})
    print_run_table(summaries)
    from sim_fleet.plots import plot_run

    try:
        pictures = f", layers {plot_run(out)}"
    except ValueError as err:  # nothing mapped yet (a very short run)
        pictures = f", no layers picture: {err}"
    print(f"outputs in {out}/ (summary {path}{pictures})")
    return 0 if not any(s["fell"] for s in summaries) else 1


def cmd_bench(args: argparse.Namespace) -> int:
    from sim_fleet.acceptance import main as bench_main

    return bench_main(quick=args.quick, only=args.only, out=args.out, state_estimate=args.state_estimate,
                      sensors=args.sensors)


def cmd_explore(args: argparse.Namespace) -> int:
    from sim_fleet.fleet.explore import run_explore
    from sim_fleet.fleet.explore_report import print_exploration
    from sim_fleet.report import print_run_table
    from sim_fleet.terrains.friction import field_params
    from sim_fleet.terrains.registry import make_terrain

    settings = _settings(args)
    out = args.out or Path("runs") / time.strftime("explore-%Y%m%d-%H%M%S")
    terrain = make_terrain(settings.terrain, friction_field=field_params(settings.friction_field))
    terrain.export_truth(out)
    summaries, figures = run_explore(settings, terrain, out, list(settings.connect), settings.server_url,
                                     progress=not args.no_progress)
    print_run_table(summaries)
    print_exploration(figures)
    print(f"outputs in {out}/ (exploration.json, {', '.join(Path(p).name for p in figures['pictures'])})")
    return 0 if not any(s["fell"] for s in summaries) else 1


DEMO_DEFAULTS: dict[str, Any] = {"scouts": 3, "duration_s": 300.0}
"""The demo's team mission unless a flag, variable or file says otherwise: 3 scouts (what 2 cores keep
at real time on the onboard estimator) explore the lunar field for 5 minutes of mission time."""


def demo_settings(args: argparse.Namespace) -> SimSettings:
    """The demo's settings: :data:`DEMO_DEFAULTS` unless a flag, variable or file says otherwise;
    ``--connect`` is parsed (old command lines keep working) but the demo's scouts always connect to its
    own router."""
    settings = _settings(args)
    if "connect" in settings.model_fields_set:
        print("sim-fleet demo: --connect is ignored: the demo's scouts connect to its own router (--listen)",
              file=sys.stderr)
    unset = {k: v for k, v in DEMO_DEFAULTS.items() if k not in settings.model_fields_set}
    return settings.model_copy(update=unset) if unset else settings


def cmd_demo(args: argparse.Namespace) -> int:
    from sim_fleet.fleet.demo import main as demo_main

    return demo_main(demo_settings(args), exit_when_done=args.exit_when_done, out=args.out, secure=args.secure)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler = {"run": cmd_run, "explore": cmd_explore, "bench": cmd_bench, "demo": cmd_demo,
               "experiment": cmd_experiment}[args.command]
    from agent.errors import AgentError
    from schemas.settings import SettingsFileError

    try:
        return handler(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (AgentError, SettingsFileError, ValueError) as err:  # also raised inside a scout process
        hint = " (is a fusion server or router running there? --no-publish runs offline)" \
            if "connect" in str(err) else ""
        print(f"sim-fleet {args.command}: {err}{hint}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
