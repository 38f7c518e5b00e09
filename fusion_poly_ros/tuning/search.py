"""The search of `fusion-poly tune` on Ray Tune: Optuna's TPE sampler or a per-class coordinate search.

Both run as Ray Tune searchers on the same Tuner, locally or on a cluster (session.ray_session). Trials are
suggested in batches of `jobs` and each batch is finished before the next is suggested, so the sequence of
trials depends only on the seed, not on which worker finished first. Every trial's outcome, failures included,
is recorded in suggestion order.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from .space import Dimension
from .trial import Split, objective_classes, run_trial

SAMPLERS = ("optuna", "coordinate")
_NUMBER = "trial"      # key of a trial's number in its Ray config


@dataclass
class TrialRecord:
    """One trial: its number (suggestion order), tuned values, metrics or error."""

    number: int
    values: dict[str, float]
    metrics: dict[str, float] = field(default_factory=dict)
    error: str = ""

    @property
    def ok(self) -> bool:
        return not self.error and "objective" in self.metrics


def _trainable(config: dict, split: Split, base: dict, dims: list[Dimension]) -> dict:
    return run_trial(split, base, dims, {d.key: config[d.key] for d in dims})


def _searchers():
    from ray.tune.search import Searcher

    class Numbered(Searcher):
        """Adds the suggestion number to every config of `inner`."""

        def __init__(self, inner) -> None:
            super().__init__(metric="objective", mode="max")
            self.inner, self.count = inner, 0

        def set_search_properties(self, metric, mode, config, **spec) -> bool:
            return True

        def suggest(self, trial_id: str):
            config = self.inner.suggest(trial_id)
            if isinstance(config, dict):
                config = {**config, _NUMBER: self.count}
                self.count += 1
            return config

        def on_trial_complete(self, trial_id: str, result=None, error: bool = False) -> None:
            self.inner.on_trial_complete(trial_id, result=result, error=error)

    class Coordinate(Searcher):
        """One dimension at a time over a grid of values, the others at their best so far; each dimension is
        judged by its own class's AMOTA (overall AMOTA for a non-class parameter). The base config runs with the
        first dimension's grid; a value replaces the current one only if it scores strictly higher."""

        def __init__(self, dims: Sequence[Dimension], points: int, jobs: int) -> None:
            super().__init__(metric="objective", mode="max")
            self.dims, self.points, self.jobs = list(dims), points, jobs
            self.current = {d.key: d.value(d.base) for d in dims}
            self.k = 0
            self.queue: list[float | None] = [None] + self._grid(0)      # None: the base trial
            self.pending: dict[str, float | None] = {}
            self.scored: list[tuple[float, float, dict]] = []
            self.best_metrics: dict[str, float] | None = None

        def set_search_properties(self, metric, mode, config, **spec) -> bool:
            return True

        def suggest(self, trial_id: str):
            if not self.queue:
                if self.pending:
                    return None
                if not self._advance():
                    return Searcher.FINISHED
            if len(self.pending) >= self.jobs:
                return None
            value = self.queue.pop(0)
            config = dict(self.current)
            if value is not None:
                config[self.dims[self.k].key] = value
            self.pending[trial_id] = value
            return config

        def on_trial_complete(self, trial_id: str, result=None, error: bool = False) -> None:
            value = self.pending.pop(trial_id)
            if error or not result or "objective" not in result:
                return
            if value is None:
                self.best_metrics = dict(result)
            else:
                self.scored.append((self._score(result, self.dims[self.k]), value, dict(result)))

        def _score(self, metrics: Mapping[str, float], d: Dimension) -> float:
            return float(metrics[f"amota.{d.cls}" if d.cls else "amota"])

        def _advance(self) -> bool:
            """Settle the finished dimension, queue the next one's grid; False when all are done."""
            if self.scored:
                d = self.dims[self.k]
                here = self._score(self.best_metrics, d) if self.best_metrics else float("-inf")
                score, value, metrics = max(self.scored, key=lambda s: (s[0], -s[1]))   # ties: the lower value
                if score > here:
                    self.current[d.key], self.best_metrics = value, metrics
            self.scored = []
            self.k += 1
            if self.k >= len(self.dims):
                return False
            self.queue = self._grid(self.k)
            return bool(self.queue) or self._advance()

        def _grid(self, k: int) -> list[float]:
            d = self.dims[k]
            return [v for v in d.grid(self.points) if v != self.current[d.key]]

    return Numbered, Coordinate


def planned_trials(dims: Sequence[Dimension], sampler: str, trials: int, points: int) -> int:
    """How many trials the search runs: `trials` for optuna; base + each dimension's grid for coordinate."""
    if sampler == "optuna":
        return trials
    return 1 + sum(len([v for v in d.grid(points) if v != d.value(d.base)]) for d in dims)


def _search_alg(dims: Sequence[Dimension], sampler: str, jobs: int, seed: int, points: int):
    Numbered, Coordinate = _searchers()
    if sampler == "coordinate":
        return Numbered(Coordinate(dims, points, jobs))
    import optuna
    from optuna.distributions import FloatDistribution, IntDistribution
    from ray.tune.search import ConcurrencyLimiter
    from ray.tune.search.optuna import OptunaSearch
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    space = {d.key: IntDistribution(int(d.low), int(d.high)) if d.integer else FloatDistribution(d.low, d.high)
             for d in dims}
    inner = OptunaSearch(space=space, metric="objective", mode="max",
                         points_to_evaluate=[{d.key: d.value(d.base) for d in dims}],
                         sampler=optuna.samplers.TPESampler(seed=seed))
    return Numbered(ConcurrencyLimiter(inner, max_concurrent=jobs, batch=True))


def _error_text(err: BaseException) -> str:
    """The exception that ended a Ray trial (unwrapped from Ray's task error), as 'Type: message'."""
    while getattr(err, "cause", None) is not None and err.cause is not err:
        err = err.cause
    lines = [line for line in str(err).splitlines() if line.strip()]
    text = lines[-1].strip() if lines else ""
    name = type(err).__name__
    return text if text.split(":")[0].endswith(name) else f"{name}: {text}"


def _progress_callback(total: int, classes: Sequence[str], records: dict, progress: bool):
    from ray.tune import Callback
    from tqdm import tqdm

    class Progress(Callback):
        """Trials done and the best objective so far; records every trial's outcome."""

        def __init__(self) -> None:
            self.bar = None             # made at the first trial: the Tuner pickles its callbacks first
            self.best, self.failed = float("-inf"), 0

        def __getstate__(self) -> dict:
            return {**self.__dict__, "bar": None}

        def on_trial_start(self, iteration, trials, trial, **info) -> None:
            if self.bar is None:
                self.bar = tqdm(total=total, desc="tune", unit="trial", disable=not progress)

        def _record(self, trial, **kw) -> TrialRecord:
            self.on_trial_start(0, [], trial)
            n = int(trial.config[_NUMBER])
            rec = records.setdefault(n, TrialRecord(n, {k: v for k, v in trial.config.items() if k != _NUMBER}))
            for key, value in kw.items():
                setattr(rec, key, value)
            self.bar.update()
            self.bar.set_postfix_str(f"best {', '.join(classes) or 'overall'} AMOTA {self.best:.4f}"
                                     + (f", {self.failed} failed" if self.failed else ""))
            return rec

        def on_trial_complete(self, iteration, trials, trial, **info) -> None:
            metrics = {k: float(v) for k, v in (trial.last_result or {}).items()
                       if k == "objective" or k == "seconds" or k.startswith("amota")}
            if "objective" in metrics:
                self.best = max(self.best, metrics["objective"])
            self._record(trial, metrics=metrics)

        def on_trial_error(self, iteration, trials, trial, **info) -> None:
            self.failed += 1
            self._record(trial, error="failed")       # the exception is read from the results after the run

        def on_experiment_end(self, trials, **info) -> None:
            if self.bar is not None:
                self.bar.close()

    return Progress()


def run_search(split: Split, base: dict, dims: Sequence[Dimension], *, sampler: str, trials: int, jobs: int,
               seed: int, points: int, storage: Path, progress: bool = True) -> list[TrialRecord]:
    """Every trial of the search in suggestion order (Ray must be initialised: session.ray_session)."""
    from ray import tune
    total = planned_trials(dims, sampler, trials, points)
    records: dict[int, TrialRecord] = {}
    trainable = tune.with_resources(tune.with_parameters(_trainable, split=split, base=base, dims=list(dims)),
                                    {"cpu": 1})
    tuner = tune.Tuner(
        trainable,
        tune_config=tune.TuneConfig(search_alg=_search_alg(dims, sampler, jobs, seed, points),
                                    num_samples=total, reuse_actors=False),
        run_config=tune.RunConfig(name="tune", storage_path=str(Path(storage).resolve()), verbose=0,
                                  callbacks=[_progress_callback(total, objective_classes(dims), records, progress)],
                                  failure_config=tune.FailureConfig(max_failures=0, fail_fast=False),
                                  log_to_file=False))
    for result in tuner.fit():
        if result.error is not None and _NUMBER in (result.config or {}):
            records[int(result.config[_NUMBER])].error = _error_text(result.error)
    return [records[n] for n in sorted(records)]
