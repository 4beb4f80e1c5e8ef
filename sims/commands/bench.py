"""``lanechange bench NAME``: the speed and accuracy benchmarks under benchmarks/.

Each benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> dict``
(and may expose ``check_arguments(args)``, raising ValueError on a bad flag before any
work); the dict is printed as JSON with ``--json`` and as an aligned table otherwise.
"""

from __future__ import annotations

import argparse
import importlib
import json
from typing import Any

BENCHMARKS: dict[str, str] = {
    "data": "benchmarks.data_pipeline",
    "predictor": "benchmarks.predictor_inference",
    "predictor-transfer": "benchmarks.predictor_transfer",
    "agent": "benchmarks.agent_episodes",
    "closed-loop": "benchmarks.closed_loop",
    "planner": "benchmarks.planner",
    "risk": "benchmarks.risk",
    "intent-cost": "benchmarks.intent_cost",
    "tracker": "benchmarks.tracker",
    "native-reference": "benchmarks.native_reference",
    "lateral": "benchmarks.lateral",
}


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark (see BENCHMARKS.md)")
    names = parser.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    for name, module_name in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        sub = names.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0])
        sub.add_argument("--json", action="store_true", help="print the figures as JSON")
        module.add_arguments(sub)
        sub.set_defaults(handler=_handler(module_name))


def _handler(module_name: str) -> Any:
    def handle(args: argparse.Namespace) -> int:
        from sims.cli import begin_work

        check_numbers(args)
        module = importlib.import_module(module_name)
        if hasattr(module, "check_arguments"):  # a benchmark's own checks, before any work
            from sims.cli import CommandError

            try:
                module.check_arguments(args)
            except ValueError as error:
                raise CommandError(str(error)) from None
        begin_work()
        figures = module.run(args)
        print_figures(figures, as_json=args.json)
        return 0

    return handle


def check_numbers(args: argparse.Namespace) -> None:
    """Every numeric benchmark flag (counts, seconds, seeds, densities) is a finite
    number >= 0, before the benchmark runs."""
    import math

    from sims.cli import CommandError

    for name, value in vars(args).items():
        if isinstance(value, int | float) and not isinstance(value, bool) and not (
                math.isfinite(value) and value >= 0):
            raise CommandError(f"--{name.replace('_', '-')}: expected a finite number >= 0, "
                               f"got {value}")


def print_figures(figures: dict[str, Any], as_json: bool) -> None:
    if as_json:
        from predictors.outputs import strict_json_dumps

        print(strict_json_dumps(figures))
        return
    width = max((len(k) for k in figures), default=0)
    for key, value in figures.items():
        shown = f"{value:.4g}" if isinstance(value, float) else json.dumps(value)
        print(f"{key:<{width}}  {shown}")
