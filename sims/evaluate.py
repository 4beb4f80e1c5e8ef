"""Many seeded episodes of one planner on one scenario: in-process, in a local
process pool, or on Ray.

Episode ``k`` of a run with base seed ``S`` always has the seed
``episode_seeds(S, n)[k]`` (numpy SeedSequence children), and every episode
builds a fresh planner, perception and traffic from that seed alone, so the
results do not depend on the backend, the worker count or the order in which
the episodes finish.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.settings import PlannerSettings
from sims.env import HighwayWorld, SimSettings
from sims.episode import EpisodeResult, run_episode
from sims.scenarios import Scenario

BACKENDS: tuple[str, ...] = ("local", "ray")


@dataclass(frozen=True)
class EvaluationJob:
    """What to evaluate; picklable, so it travels to the workers as it is."""

    planner: str
    scenario: Scenario
    episodes: int
    seed: int
    settings: SimSettings = field(default_factory=SimSettings)
    sensing_source: str | None = None
    duration_s: float | None = None
    planner_settings: PlannerSettings | None = None
    """Settings of the MPC planners (default: configs/planner/default.yaml)."""

    def __post_init__(self) -> None:
        from sims.baselines import PLANNERS

        if self.planner not in PLANNERS:
            raise ValueError(f"unknown planner {self.planner!r}; available: {sorted(PLANNERS)}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration must be positive, got {self.duration_s}")


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The seed of every episode of a run, independent of how the run is split."""
    children = np.random.SeedSequence(int(seed)).spawn(episodes)
    return [int(child.generate_state(1)[0] % (2**31 - 1)) for child in children]


_WORLDS: dict[str, HighwayWorld] = {}
"""Per process: one highway-env environment per scenario (reset per episode)."""


def run_job_episode(job: EvaluationJob, episode: int) -> EpisodeResult:
    """Episode ``episode`` of ``job``: a fresh planner, the episode's own seed."""
    from sims.baselines import ORACLE_PLANNERS, make_planner

    key = repr((job.scenario, job.settings))
    world = _WORLDS.get(key)
    if world is None:
        world = _WORLDS[key] = HighwayWorld(job.scenario, job.settings)
    seed = episode_seeds(job.seed, job.episodes)[episode]
    return run_episode(make_planner(job.planner, job.planner_settings), job.scenario, seed,
                       episode=episode,
                       settings=job.settings, sensing_source=job.sensing_source,
                       oracle=job.planner in ORACLE_PLANNERS, duration_s=job.duration_s,
                       world=world)


def single_threaded() -> None:
    """One episode is one core's worth of work: torch's intra-op thread pool (the
    learned intent model) only oversubscribes the cores the episodes already fill
    (10x slower decisions measured with 2 threads on a loaded 2-core machine)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def _run_indexed(args: tuple[EvaluationJob, int]) -> EpisodeResult:
    return run_job_episode(*args)


def evaluate(job: EvaluationJob, workers: int = 1, backend: str = "local",
             progress: bool = False) -> list[EpisodeResult]:
    """Every episode of ``job``, in episode order."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if backend == "ray":
        return _evaluate_ray(job, workers)
    tasks = [(job, k) for k in range(job.episodes)]
    if workers == 1:
        single_threaded()
        return [_run_indexed(task) for task in _progress(tasks, progress, job)]
    # fork: the workers inherit the imported modules instead of re-importing torch
    context = multiprocessing.get_context("fork")
    pool = ProcessPoolExecutor(max_workers=min(workers, job.episodes), mp_context=context,
                               initializer=_worker_init)
    try:
        results = list(_progress(pool.map(_run_indexed, tasks), progress, job))
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown()
    return results


def _worker_init() -> None:
    """Workers leave Ctrl-C to the parent (which stops them): a worker's own
    KeyboardInterrupt would only print a traceback per process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_threaded()


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Stop the workers now rather than after their running episodes (Ctrl-C, or one
    episode failed): queued episodes are cancelled, running ones terminated."""
    processes = dict(getattr(pool, "_processes", None) or {})  # private, but no public way
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes.values():
        process.terminate()


def _progress(items: Any, enabled: bool, job: EvaluationJob) -> Any:
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, total=job.episodes, desc=f"{job.planner} on {job.scenario.name}",
                unit="episode", mininterval=2.0)


def _ray_episode(job: EvaluationJob, episode: int) -> EpisodeResult:
    """A Ray task: one episode on a worker set to one torch thread, as the local
    pool's workers are (Ray only sets OMP_NUM_THREADS for its tasks)."""
    single_threaded()
    return run_job_episode(job, episode)


def _evaluate_ray(job: EvaluationJob, workers: int) -> list[EpisodeResult]:
    """The episodes as Ray tasks of one CPU each. Without RAY_ADDRESS: a new local Ray
    of ``workers`` CPUs, shut down afterwards. With RAY_ADDRESS (``ray.init`` reads
    it): that cluster, whose own CPUs set the parallelism (``num_cpus`` must not be
    passed when joining a running cluster). An already initialised Ray is used as
    it is and left running."""
    try:
        import ray
    except ImportError as error:
        raise ValueError("the ray backend needs Ray: pip install 'lanechange[ray]' "
                         "(or pip install ray), or use --backend local") from error
    started = not ray.is_initialized()
    if started:
        if os.environ.get("RAY_ADDRESS"):
            ray.init(log_to_driver=False)
        else:
            # "local": a fresh instance even when another Ray runs on this machine.
            ray.init(address="local", num_cpus=workers, include_dashboard=False,
                     log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(_ray_episode)
        job_ref = ray.put(job)
        futures = [remote.remote(job_ref, k) for k in range(job.episodes)]
        results: list[EpisodeResult] = ray.get(futures)
    finally:
        if started:
            ray.shutdown()
    return sorted(results, key=lambda r: r.episode)
