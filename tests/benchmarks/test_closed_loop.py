"""What bench closed-loop derives from its timings (the timings themselves are not tested)."""

from __future__ import annotations

import argparse

import pytest

from benchmarks.closed_loop import add_arguments, balanced_makespan, check_arguments


def test_the_pool_deals_episodes_to_the_first_free_worker() -> None:
    assert balanced_makespan([1.0] * 8, 2) == 4.0
    assert balanced_makespan([3.0, 1.0, 1.0, 1.0], 2) == 3.0  # the long one sets it
    # in order: 2 -> A, 2 -> B, 1 -> A (3), 3 -> B (5): a bad tail, not the best split (4)
    assert balanced_makespan([2.0, 2.0, 1.0, 3.0], 2) == 5.0
    assert balanced_makespan([5.0, 1.0], 1) == 6.0


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_the_second_planner_rate_must_divide_the_loop_s() -> None:
    check_arguments(_args("--planner-hz", "2"))
    with pytest.raises(ValueError, match=r"--planner-hz: planner_hz must be a whole divisor"
                                         r".*got 4"):
        check_arguments(_args("--planner-hz", "4"))
    with pytest.raises(ValueError, match=r"--episodes and --speedup-episodes must be >= 1"):
        check_arguments(_args("--episodes", "0"))


def test_a_bad_planner_config_is_refused_before_the_run(tmp_path) -> None:
    good = tmp_path / "float32.yaml"
    good.write_text("intent:\n  model_precision: float32\n")
    check_arguments(_args("--planner-config", str(good)))
    bad = tmp_path / "bad.yaml"
    bad.write_text("intent:\n  model_precison: int8\n")
    with pytest.raises(ValueError, match=r"--planner-config: .*bad.yaml.*model_precison"):
        check_arguments(_args("--planner-config", str(bad)))
