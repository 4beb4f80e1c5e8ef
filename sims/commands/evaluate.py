"""``lanechange evaluate | compare | demo``: closed-loop scoring in highway-env."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from sims.cli import seed as cli_seed

DEMO_PLANNERS: tuple[str, ...] = ("hybrid", "idm-mobil")
DEMO_EPISODES = 3
DEMO_DURATION_S = 20.0  # [s] per episode: the demo must stay well under 3 minutes on 2 cores
DEMO_SEED = 7


def register(subparsers: Any) -> None:
    ev = subparsers.add_parser("evaluate", help="score one planner on one scenario (collision "
                               "rate with its Wilson interval, speed, comfort, latency)")
    ev.add_argument("--planner", required=True, help=_planner_help())
    ev.add_argument("--scenario", default="nominal",
                    help="a name in configs/scenarios/ or a path to a scenario YAML")
    _common(ev)
    ev.add_argument("--json", type=Path, help="write the summary JSON here")
    ev.add_argument("--csv", type=Path, help="write one CSV row per episode here")
    ev.set_defaults(handler=_evaluate)

    cmp = subparsers.add_parser("compare", help="several planners on the same seeds: a table "
                                "and a PNG bar chart with the 95 %% intervals")
    cmp.add_argument("--planners", default="hybrid,idm-mobil,mpc-cv",
                     help="comma-separated planner names (default: %(default)s)")
    cmp.add_argument("--scenario", nargs="+", default=["nominal"],
                     help="one or more scenario names or YAML paths")
    _common(cmp)
    cmp.add_argument("--out", type=Path, default=Path("compare_out"),
                     help="folder for the CSVs, summary.json and compare.png")
    cmp.set_defaults(handler=_compare)

    demo = subparsers.add_parser("demo", help="the main job: the hybrid planner against "
                                 "IDM/MOBIL on the nominal scenario, table, plot and GIF")
    demo.add_argument("--out", type=Path, default=Path("demo_out"),
                      help="folder for the outputs (default: %(default)s)")
    demo.add_argument("--episodes", type=int, default=DEMO_EPISODES)
    demo.add_argument("--duration", type=float, default=DEMO_DURATION_S,
                      help="seconds per episode (default: %(default)s)")
    demo.add_argument("--workers", type=int, default=2)
    demo.add_argument("--seed", type=cli_seed, default=DEMO_SEED)
    demo.add_argument("--video", default="gif", choices=("gif", "mp4", "none"))
    demo.set_defaults(handler=_demo)


def _planner_help() -> str:
    from sims.baselines import PLANNERS

    return "one of " + ", ".join(PLANNERS)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=cli_seed, default=0, help="base seed; episode seeds derive "
                        "from it, whatever the backend and worker count")
    parser.add_argument("--workers", type=int, default=1, help="parallel episodes")
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    parser.add_argument("--duration", type=float, default=None,
                        help="cap every episode at this many seconds (default: the scenario's)")
    parser.add_argument("--sensing", choices=("truth", "tracker"), default=None,
                        help="override the scenario's sensing source")
    parser.add_argument("--action", choices=("continuous", "meta"), default="continuous",
                        help="highway-env action space the decision is mapped onto")
    parser.add_argument("--planner-hz", type=int, default=10,
                        help="planner calls per second, a divisor of the loop's 10 Hz; between "
                        "calls the ego follows the last plan (default: %(default)s)")
    parser.add_argument("--progress", action="store_true", help="show a progress bar")
    parser.add_argument("--planner-config", type=Path, default=None,
                        help="planner settings YAML for hybrid / mpc-cv / mpc-oracle (default: "
                        "configs/planner/default.yaml; the IDM planners ignore it)")


def _job(args: argparse.Namespace, planner: str, scenario_arg: str) -> Any:
    from sims.env import SimSettings
    from sims.evaluate import EvaluationJob
    from sims.scenarios import load_scenario

    config = getattr(args, "planner_config", None)
    planner_settings = None
    if config is not None:
        import yaml

        from planner.settings import PlannerSettings
        from sims.cli import CommandError

        try:
            planner_settings = PlannerSettings.from_yaml(config)
        except (OSError, ValueError, yaml.YAMLError) as error:
            raise CommandError(f"--planner-config: {error}") from error
    return EvaluationJob(planner=planner, scenario=load_scenario(scenario_arg),
                         episodes=args.episodes, seed=args.seed,
                         settings=SimSettings(action=getattr(args, "action", "continuous"),
                                              planner_hz=getattr(args, "planner_hz", 10)),
                         sensing_source=getattr(args, "sensing", None),
                         duration_s=args.duration, planner_settings=planner_settings)


def _with_provenance(summary: dict[str, Any], job: Any, args: argparse.Namespace
                     ) -> dict[str, Any]:
    """The summary plus what reproduces it: the base seed, the planner settings file and
    the settings themselves (null for the IDM planners, which drive by highway-env's
    parameters), the scenario as it was read, and the run's overrides (null: the
    scenario's own sensing / duration)."""
    from dataclasses import asdict

    from planner.settings import DEFAULT_CONFIG_PATH, PlannerSettings
    from sims.baselines import SETTINGS_PLANNERS

    config = getattr(args, "planner_config", None)
    uses_settings = job.planner in SETTINGS_PLANNERS
    settings = (job.planner_settings or PlannerSettings.from_yaml()) if uses_settings else None
    return {**summary, "seed": job.seed,
            "planner_config": (str(Path(config or DEFAULT_CONFIG_PATH).resolve())
                               if uses_settings else None),
            "planner_settings": asdict(settings) if settings is not None else None,
            "scenario_definition": asdict(job.scenario),
            "sim": asdict(job.settings),
            "sensing_source": job.sensing_source, "duration_s": job.duration_s}


def _check_run_flags(args: argparse.Namespace) -> None:
    """The numeric flags every run shares, before anything is built."""
    from sims.cli import CommandError
    from sims.env import SimSettings

    if args.workers < 1:
        raise CommandError(f"--workers: expected a positive number of workers, got "
                           f"{args.workers}")
    if args.episodes < 1:
        raise CommandError(f"--episodes: expected at least 1 episode, got {args.episodes}")
    if getattr(args, "backend", "local") == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise CommandError("--backend ray needs Ray: pip install 'lanechange[ray]' (or pip "
                               "install ray), or use --backend local")
    planner_hz = getattr(args, "planner_hz", 10)
    try:
        SimSettings(planner_hz=planner_hz)
    except ValueError as error:
        raise CommandError(f"--planner-hz: {error}") from error
    duration = getattr(args, "duration", None)
    if duration is not None and not (duration > 0 and duration < float("inf")):
        raise CommandError(f"--duration: expected a positive, finite number of seconds, "
                           f"got {duration}")


def _evaluate(args: argparse.Namespace) -> int:
    from predictors.outputs import check_output_file
    from sims.cli import CommandError, begin_work
    from sims.commands.bench import print_figures
    from sims.evaluate import evaluate
    from sims.report import summarize, write_csv, write_json

    _check_run_flags(args)
    if args.json:
        check_output_file(args.json, "--json")
    if args.csv:
        check_output_file(args.csv, "--csv")
    job = _job(args, args.planner, args.scenario)
    begin_work()
    try:
        results = evaluate(job, workers=args.workers, backend=args.backend,
                           progress=args.progress)
    except ImportError as error:
        raise CommandError(str(error)) from error
    summary = _with_provenance(summarize(results), job, args)
    print_figures(summary, as_json=True)
    if args.json:
        print(f"summary: {write_json(summary, args.json)}")
    if args.csv:
        print(f"episodes: {write_csv(results, args.csv)}")
    return 0


def run_comparison(args: argparse.Namespace, planners: list[str], scenarios: list[str],
                   out: Path) -> list[dict[str, Any]]:
    """Every planner on every scenario with the same seeds; writes per-run CSVs.

    Every planner name, scenario and output path is checked before the first run."""
    from predictors.outputs import check_output_dir
    from sims.cli import begin_work
    from sims.evaluate import evaluate
    from sims.report import paired_speed_gain, summarize, write_csv, write_json

    _check_run_flags(args)
    check_output_dir(out, "--out")
    reference = reference_planner(planners)
    jobs = {(scenario, planner): _job(args, planner, scenario)
            for scenario in scenarios for planner in planners}
    begin_work()
    summaries = []
    for scenario in scenarios:
        runs, mine = {}, {}
        for planner in planners:
            job = jobs[scenario, planner]
            runs[planner] = evaluate(job, workers=args.workers, backend=args.backend,
                                     progress=getattr(args, "progress", False))
            write_csv(runs[planner], out / f"{planner}__{job.scenario.name}.csv")
            mine[planner] = _with_provenance(summarize(runs[planner]), job, args)
            # written now, so an interrupted compare keeps what has run
            write_json(mine[planner], out / f"{planner}__{job.scenario.name}.json")
        for planner, summary in mine.items():
            summary["speed_vs_reference"] = (paired_speed_gain(runs[planner], runs[reference])
                                             if planner != reference else None)
            write_json(summary, out / f"{planner}__{job.scenario.name}.json")
            summaries.append(summary)
    return summaries


def planner_list(text: str) -> list[str]:
    """``--planners``: comma-separated names, repeats dropped (first kept), none refused."""
    from sims.cli import CommandError

    planners = list(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    if not planners:
        raise CommandError("--planners: no planner named")
    return planners


def reference_planner(planners: list[str]) -> str:
    """The baseline the others' speeds are compared with: IDM/MOBIL when it runs (the
    issue's +5 % target is against it), else the first planner."""
    return "idm-mobil" if "idm-mobil" in planners else planners[0]


def _compare(args: argparse.Namespace) -> int:
    from sims.report import bar_chart, comparison_table, speed_gain_table, write_json

    summaries = run_comparison(args, planner_list(args.planners), args.scenario, args.out)
    print(comparison_table(summaries))
    print(speed_gain_table(summaries))
    print(f"summary: {write_json(summaries, args.out / 'summary.json')}")
    print(f"chart:   {bar_chart(summaries, args.out / 'compare.png')}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from predictors.outputs import atomic_write_text
    from sims.baselines import make_planner
    from sims.env import HighwayWorld, SimSettings
    from sims.episode import run_episode
    from sims.evaluate import episode_seeds, single_threaded
    from sims.report import (
        FrameRecorder,
        bar_chart,
        comparison_table,
        speed_gain_table,
        write_json,
    )
    from sims.scenarios import load_scenario

    start = time.perf_counter()
    out: Path = args.out
    args.backend, args.sensing, args.action, args.progress = "local", None, "continuous", False
    print(f"demo: {', '.join(DEMO_PLANNERS)} on the nominal scenario, {args.episodes} "
          f"episodes x {args.duration:g} s, seed {args.seed}, {args.workers} workers")
    summaries = run_comparison(args, list(DEMO_PLANNERS), ["nominal"], out)
    report = comparison_table(summaries) + "\n" + speed_gain_table(summaries)
    print(report)
    paths = {"summary": write_json(summaries, out / "summary.json"),
             "chart": bar_chart(summaries, out / "compare.png")}
    for planner in DEMO_PLANNERS:
        paths[f"episodes ({planner})"] = out / f"{planner}__nominal.csv"
    if args.video != "none":
        single_threaded()
        scenario = load_scenario("nominal")
        world = HighwayWorld(scenario, SimSettings(), render=True)
        recorder = FrameRecorder(every=2)
        run_episode(make_planner("hybrid"), scenario, episode_seeds(args.seed,
                    args.episodes)[0], duration_s=args.duration, world=world, on_step=recorder)
        world.close()
        paths["video"] = recorder.save(out / f"hybrid_episode.{args.video}", fps=5.0)
    atomic_write_text(out / "table.txt", report + "\n")
    paths["table"] = out / "table.txt"
    for name, path in paths.items():
        print(f"{name + ':':<22} {path}")
    print(f"demo finished in {time.perf_counter() - start:.0f} s")
    return 0
