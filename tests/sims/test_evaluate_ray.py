"""The Ray backend on a local Ray of two workers gives exactly the local results."""

from __future__ import annotations

from dataclasses import replace

import pytest

ray = pytest.importorskip("ray", reason="the Ray backend needs pip install -e '.[ray]'")

from sims.evaluate import EvaluationJob, evaluate  # noqa: E402
from sims.scenarios import load_scenario  # noqa: E402


def test_ray_with_two_workers_equals_the_local_pool(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a local Ray, not someone's cluster
    nominal = load_scenario("nominal")
    light = replace(nominal, name="light", env_config={**nominal.env_config,
                                                       "vehicles_count": 15})
    job = EvaluationJob("hybrid", light, episodes=4, seed=7, duration_s=1.5)
    local = evaluate(job, workers=2)  # the local process pool
    on_ray = evaluate(job, workers=2, backend="ray")
    assert not ray.is_initialized()  # the Ray it started is shut down
    assert [r.episode for r in on_ray] == [0, 1, 2, 3]
    assert [r.outcome() for r in on_ray] == [r.outcome() for r in local]
    assert len({r.seed for r in on_ray}) == 4
