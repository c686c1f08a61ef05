"""Statistics over runs: IQM and mean with stratified-bootstrap CIs, probability of
improvement, sample-efficiency measures and curve interpolation.

Following Agarwal et al. (2021, "Deep RL at the edge of the statistical
precipice"). IQM, the stratified-bootstrap CIs and the probability of improvement are
computed by rliable (its reference implementation) where its layout holds: every task
has the same number of runs of a method (a [runs, tasks] matrix). Otherwise (a sweep
with unequal seeds per task) the same definitions on numpy/scipy below compute them;
``backend(...)`` says which one a set of scores gets. Definitions:

- Scores are given per task as a 1-D array of per-run scores (tasks may have
  different run counts). Aggregates pool all runs of all tasks.
- IQM: mean of the middle 50% of the pooled scores (``scipy.stats.trim_mean``
  with 25% cut at each end).
- Stratified bootstrap: each resample draws, within every task, as many runs
  as the task has, with replacement; the CI is the percentile interval of the
  statistic over the resamples.
- Probability of improvement P(X > Y): per task, the Mann-Whitney statistic
  ``mean_{i,j} [x_i > y_j] + 0.5 [x_i == y_j]``, averaged over tasks; its CI
  resamples X's and Y's runs independently within each task.

Sample efficiency from an eval curve (steps ``s_k``, success rates ``p_k``):

- steps to first success: the first ``s_k`` with ``p_k > 0``;
- steps to convergence: the first ``s_k`` such that every evaluation from
  ``k`` to the end of the run has ``p >= threshold`` (0.8), and there are at
  least ``min_evals`` (3) such evaluations. A run that dips below the
  threshold later has not converged at the earlier step, and one lucky last
  evaluation is not convergence.
Both are NaN when not reached.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy.stats import trim_mean

RLIABLE = "rliable"
OURS = "latentnn.experiments.stats"

ArrayLike = Sequence[float] | np.ndarray
Statistic = Callable[[np.ndarray], np.ndarray]
"""Maps float [R, N] (R resamples of N pooled runs) to float [R]."""


def iqm(x: ArrayLike, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (25% trimmed at each end)."""
    return trim_mean(np.asarray(x, dtype=np.float64), 0.25, axis=axis)


def _iqm_rows(samples: np.ndarray) -> np.ndarray:
    return np.asarray(iqm(samples, axis=1))


def _mean_rows(samples: np.ndarray) -> np.ndarray:
    return samples.mean(axis=1)


STATISTICS: dict[str, Statistic] = {"iqm": _iqm_rows, "mean": _mean_rows}


def _clean(scores_by_task: Mapping[str, ArrayLike]) -> dict[str, np.ndarray]:
    out = {}
    for task, x in scores_by_task.items():
        a = np.asarray(x, dtype=np.float64).ravel()
        a = a[~np.isnan(a)]
        if len(a):
            out[task] = a
    return out


def _matrix(tasks: dict[str, np.ndarray]) -> np.ndarray | None:
    """float [runs, tasks] (rliable's layout) when every task has as many runs; else None."""
    if not tasks or len({len(x) for x in tasks.values()}) != 1:
        return None
    return np.stack(list(tasks.values()), axis=1)


def backend(*scores_by_task: Mapping[str, ArrayLike]) -> str:
    """Which library computes the aggregates of these score sets (``RLIABLE`` or ``OURS``;
    "-" when a set has no scores, so nothing is computed)."""
    if any(not _clean(s) for s in scores_by_task):
        return "-"
    try:
        import rliable  # noqa: F401
    except ImportError:
        return OURS
    ok = all(_matrix(_clean(s)) is not None for s in scores_by_task)
    return RLIABLE if ok else OURS


def _rliable_ci(
    scores: np.ndarray | list[np.ndarray],
    func: Callable[..., float],
    num_bootstrap: int,
    confidence: float,
    seed: int,
) -> tuple[float, float, float]:
    from rliable import library as rly

    with warnings.catch_warnings():
        # arch (rliable's bootstrap) deprecates the RandomState that rliable passes it
        warnings.simplefilter("ignore", FutureWarning)
        point, interval = rly.get_interval_estimates(
            {"x": scores},
            lambda *s: np.array([func(*s)]),
            reps=num_bootstrap,
            confidence_interval_size=confidence,
            random_state=np.random.RandomState(seed),
        )
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def stratified_bootstrap(
    scores_by_task: Mapping[str, ArrayLike],
    statistic: Statistic,
    num_bootstrap: int = 2000,
    seed: int = 0,
) -> np.ndarray:
    """float [num_bootstrap]: ``statistic`` of each stratified resample of the pooled runs."""
    tasks = _clean(scores_by_task)
    if not tasks:
        return np.full(num_bootstrap, np.nan)
    rng = np.random.default_rng(seed)
    parts = [x[rng.integers(0, len(x), size=(num_bootstrap, len(x)))] for x in tasks.values()]
    return statistic(np.concatenate(parts, axis=1))


def aggregate_ci(
    scores_by_task: Mapping[str, ArrayLike],
    statistic: str | Statistic = "iqm",
    num_bootstrap: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(point estimate, CI low, CI high) of ``statistic`` over the pooled runs (rliable for
    "iqm" and "mean" where ``backend`` says so)."""
    stat = STATISTICS[statistic] if isinstance(statistic, str) else statistic
    tasks = _clean(scores_by_task)
    if not tasks:
        return (np.nan, np.nan, np.nan)
    if statistic in STATISTICS and backend(tasks) == RLIABLE:
        from rliable import metrics

        func = {"iqm": metrics.aggregate_iqm, "mean": metrics.aggregate_mean}[statistic]
        return _rliable_ci(_matrix(tasks), func, num_bootstrap, confidence, seed)
    point = float(stat(np.concatenate(list(tasks.values()))[None, :])[0])
    boot = stratified_bootstrap(tasks, stat, num_bootstrap, seed)
    tail = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(boot, [tail, 100 - tail])
    return point, float(lo), float(hi)


def _poi_pairs(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x float [..., n], y float [..., m] -> P(X > Y) per leading index (ties count 1/2)."""
    gt = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    eq = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return gt + 0.5 * eq


def probability_of_improvement(
    x_by_task: Mapping[str, ArrayLike], y_by_task: Mapping[str, ArrayLike]
) -> float:
    """P(X > Y), averaged over the tasks where both methods have runs."""
    x, y = _clean(x_by_task), _clean(y_by_task)
    common = [t for t in x if t in y]
    if not common:
        return np.nan
    x, y = {t: x[t] for t in common}, {t: y[t] for t in common}
    if backend(x, y) == RLIABLE:
        from rliable import metrics

        return float(metrics.probability_of_improvement(_matrix(x), _matrix(y)))
    return float(np.mean([_poi_pairs(x[t], y[t]) for t in common]))


def probability_of_improvement_ci(
    x_by_task: Mapping[str, ArrayLike],
    y_by_task: Mapping[str, ArrayLike],
    num_bootstrap: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(P(X > Y), CI low, CI high); runs of X and of Y resampled within each task."""
    x, y = _clean(x_by_task), _clean(y_by_task)
    common = [t for t in x if t in y]
    if not common:
        return (np.nan, np.nan, np.nan)
    x, y = {t: x[t] for t in common}, {t: y[t] for t in common}
    if backend(x, y) == RLIABLE:
        from rliable import metrics

        pair = [_matrix(x), _matrix(y)]
        return _rliable_ci(
            pair, metrics.probability_of_improvement, num_bootstrap, confidence, seed
        )
    rng = np.random.default_rng(seed)
    per_task = []
    for t in common:
        xs = x[t][rng.integers(0, len(x[t]), size=(num_bootstrap, len(x[t])))]
        ys = y[t][rng.integers(0, len(y[t]), size=(num_bootstrap, len(y[t])))]
        per_task.append(_poi_pairs(xs, ys))
    boot = np.mean(per_task, axis=0)
    tail = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(boot, [tail, 100 - tail])
    return probability_of_improvement(x, y), float(lo), float(hi)


# ---- sample efficiency ----------------------------------------------------------------
def _first_step(steps: ArrayLike, hit: np.ndarray) -> float:
    """Eval step of the first True in ``hit``; NaN if none."""
    idx = np.flatnonzero(hit)
    return float(np.asarray(steps, dtype=np.float64)[idx[0]]) if len(idx) else np.nan


def steps_to_first_success(steps: ArrayLike, success: ArrayLike) -> float:
    """First eval step with a success rate above 0; NaN if never."""
    return _first_step(steps, np.asarray(success, dtype=np.float64) > 0)


def steps_to_threshold(steps: ArrayLike, success: ArrayLike, threshold: float = 0.8) -> float:
    """First eval step with a success rate >= ``threshold``; NaN if never."""
    return _first_step(steps, np.asarray(success, dtype=np.float64) >= threshold)


def steps_to_convergence(
    steps: ArrayLike, success: ArrayLike, threshold: float = 0.8, min_evals: int = 3
) -> float:
    """First eval step from which every later eval has success >= ``threshold``, with at
    least ``min_evals`` evals in that final stretch; NaN if not reached."""
    s, p = np.asarray(steps, dtype=np.float64), np.asarray(success, dtype=np.float64)
    below = np.flatnonzero(~(p >= threshold))
    start = below[-1] + 1 if len(below) else 0
    if len(p) - start < max(1, min_evals):
        return np.nan
    return float(s[start])


def lowest_after_threshold(success: ArrayLike, threshold: float = 0.8) -> float:
    """Lowest success rate of the evals after the first one >= ``threshold`` (does success
    hold once reached?); NaN if the threshold was never reached or no eval came after."""
    p = np.asarray(success, dtype=np.float64)
    hit = np.flatnonzero(p >= threshold)
    if not len(hit) or hit[0] + 1 >= len(p):
        return np.nan
    return float(p[hit[0] + 1 :].min())


def curve_area(steps: ArrayLike, success: ArrayLike, budget: float) -> float:
    """Area under the eval success curve over [0, ``budget``] env steps, divided by the
    budget (in [0, 1]): linear between evaluations from (0, 0), the last evaluation's
    value held to the budget. Unlike final success it still tells runs apart that all
    end at 1.0: the sooner success comes, the larger it is. NaN without evaluations."""
    s = np.asarray(steps, dtype=np.float64)
    p = np.asarray(success, dtype=np.float64)
    order = np.argsort(s, kind="stable")
    s, p = s[order], p[order]
    keep = s <= budget
    s, p = s[keep], p[keep]
    if budget <= 0 or not len(s):
        return np.nan
    x = np.concatenate([[0.0], s, [budget]])
    y = np.concatenate([[0.0], p, [p[-1]]])
    return float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2) / budget)


# ---- curves -------------------------------------------------------------------------
def common_grid(step_arrays: Sequence[ArrayLike], num: int | None = None) -> np.ndarray:
    """A step grid shared by several eval curves.

    If every curve was evaluated at the same steps those steps are the grid
    (no interpolation error). Otherwise (evals come every N episodes, so
    their steps differ between runs) ``num`` evenly spaced integer steps from
    the earliest first eval to the latest last eval; ``num`` defaults to the
    median number of evals per curve (2 to 200).
    """
    arrays = [np.asarray(a, dtype=np.int64) for a in step_arrays if len(a)]
    if not arrays:
        return np.zeros(0, dtype=np.int64)
    if all(len(a) == len(arrays[0]) and np.array_equal(a, arrays[0]) for a in arrays):
        return arrays[0].copy()
    lo, hi = min(int(a[0]) for a in arrays), max(int(a[-1]) for a in arrays)
    if num is None:
        num = int(np.clip(np.median([len(a) for a in arrays]), 2, 200))
    return np.unique(np.round(np.linspace(lo, hi, num)).astype(np.int64))


def interpolate(steps: ArrayLike, values: ArrayLike, grid: ArrayLike) -> np.ndarray:
    """float [G]: linear interpolation of the curve onto ``grid``; NaN outside the
    curve's own step range (no extrapolation past a run's last eval)."""
    s, v = np.asarray(steps, dtype=np.float64), np.asarray(values, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    if len(s) == 0:
        return np.full(len(g), np.nan)
    out = np.interp(g, s, v)
    out[(g < s[0]) | (g > s[-1])] = np.nan
    return out


def curve_band(
    curves: Sequence[tuple[ArrayLike, ArrayLike]], grid: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, std, n) over curves at each grid step; std is the population std
    (ddof = 0) of the curves that cover the step, n how many do."""
    g = np.asarray(grid)
    if not curves:
        z = np.full(len(g), np.nan)
        return z, z.copy(), np.zeros(len(g), dtype=np.int64)
    m = np.stack([interpolate(s, v, g) for s, v in curves])
    n = (~np.isnan(m)).sum(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: no run covers them
        mean, std = np.nanmean(m, axis=0), np.nanstd(m, axis=0)
    return mean, std, n
