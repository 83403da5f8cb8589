"""Statistics for comparing two methods on the same images (plain numpy / scipy).

Every comparison here is of two methods A and B evaluated on the same units (images): ``a[i]``
and ``b[i]`` are A's and B's value of one metric (e.g. MSE, lower is better) on unit ``i``.

* :func:`match_by_name` pairs two lists of per-image records by their ``name``.
* :func:`paired_bootstrap`: the mean difference and the ratio of means, with percentile 95%
  intervals from resampling the units with replacement.
* :func:`clustered_bootstrap`: the same, resampling whole clusters (e.g. the people of a test
  set) so that the images of one person, which are not independent, are drawn together.
* :func:`clustered_mean`: one method's mean of a metric with a 95% interval from resampling
  whole clusters (the people), for reporting a single method's score.
* :func:`t_interval`: the Student-t interval of a mean over a few independent repeats (e.g.
  one value per training seed).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

__all__ = ["lagged_correlation", "match_by_name", "paired_bootstrap", "clustered_bootstrap", "clustered_mean",
           "t_interval", "ratio_of_means"]

#: the smallest denominator of a ratio of means (a B that is exactly 0 everywhere)
_TINY = 1e-12


def ratio_of_means(a, b) -> float:
    """``mean(a) / max(mean(b), 1e-12)``."""
    return float(np.mean(a) / max(np.mean(b), _TINY))


def match_by_name(a: Sequence[Mapping], b: Sequence[Mapping], key: str,
                  *, strict: bool = True) -> np.ndarray:
    """The values of ``key`` of the images both A and B have, paired by ``name``.

    ``a``, ``b``: per-image records, dicts with a ``name`` and ``key`` (e.g. the
    ``per_image`` lists of a metrics JSON). Returns an ``(n, 2)`` float64 array, row ``i`` =
    (A's value, B's value) of one image, in the order of ``a``.

    ``strict=True`` (default): every name of A must be in B and the other way round, names
    must be unique on each side and every value present (not None); otherwise ValueError
    naming the records that do not match. ``strict=False``: the images of A whose name B
    also has and where both values are present, others silently left out (a name repeated
    in B: its last record counts).
    """
    if not strict:
        vb = {r["name"]: r.get(key) for r in b}
        return np.array([(r[key], vb[r["name"]]) for r in a
                         if r.get(key) is not None and vb.get(r["name"]) is not None],
                        dtype=np.float64).reshape(-1, 2)
    side = {}
    for label, recs in (("A", a), ("B", b)):
        names = [r["name"] for r in recs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"{label} has several records named {_few(dup)}")
        missing = [r["name"] for r in recs if r.get(key) is None]
        if missing:
            raise ValueError(f"{label} has no {key!r} for {_few(missing)}")
        side[label] = {r["name"]: r[key] for r in recs}
    only_a = [n for n in side["A"] if n not in side["B"]]
    only_b = [n for n in side["B"] if n not in side["A"]]
    if only_a or only_b:
        parts = ([f"{len(only_a)} only in A ({_few(only_a)})"] if only_a else []) + \
                ([f"{len(only_b)} only in B ({_few(only_b)})"] if only_b else [])
        raise ValueError("the records do not match by name: " + ", ".join(parts) +
                         "; compare the same images (or pass strict=False to use the shared ones)")
    return np.array([(v, side["B"][n]) for n, v in side["A"].items()],
                    dtype=np.float64).reshape(-1, 2)


def _few(names: Sequence, k: int = 5) -> str:
    shown = ", ".join(repr(n) for n in list(names)[:k])
    return shown + (f" and {len(names) - k} more" if len(names) > k else "")


def _pair_arrays(a, b) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"a and b must be matched values of the same units, got {a.size} "
                         f"and {b.size} values")
    return a, b


def _ci95(samples: np.ndarray) -> list[float]:
    return [float(v) for v in np.percentile(samples, [2.5, 97.5])]


def _cluster_draws(labels: np.ndarray, n_boot: int, seed, what: str):
    """``(sorted cluster names, each unit's cluster index, times (n_boot, K))``: how often
    each of the K clusters is drawn in each resample of K clusters with replacement, from
    ``default_rng(seed).integers(0, K, size=(n_boot, K))``."""
    names, inverse = np.unique(labels, return_inverse=True)
    k = len(names)
    if k < 2:
        raise ValueError(f"a clustered {what} needs at least 2 clusters, got {k}")
    idx = np.random.default_rng(seed).integers(0, k, size=(n_boot, k))
    times = np.zeros((n_boot, k))
    np.add.at(times, (np.arange(n_boot)[:, None], idx), 1.0)
    return names, inverse, times


def paired_bootstrap(a, b, n_boot: int = 2000, seed=0) -> dict:
    """A against B on matched units, with a bootstrap over the units.

    ``a``, ``b``: 1-d arrays of the same length n >= 2, ``a[i]`` and ``b[i]`` the two
    methods' values on unit ``i`` (e.g. from :func:`match_by_name`). ``seed``: an int, or a
    numpy Generator to draw from.

    With d_i = a_i - b_i, returns

    * ``n``;
    * ``mean_diff`` = mean(d) and ``diff_ci95``, the 2.5 and 97.5 percentiles of mean(d*) over
      ``n_boot`` resamples d* (n units drawn with replacement);
    * ``ratio`` = mean(a) / mean(b) and ``ratio_ci95``, percentiles of mean(a*) / mean(b*)
      over the same resamples (the units drawn together for both);
    * ``a_better``, the share of units with a_i < b_i.

    The resamples are ``default_rng(seed).integers(0, n, size=(n_boot, n))``: the same seed
    and inputs give the same numbers.
    """
    a, b = _pair_arrays(a, b)
    n = len(a)
    if n < 2:
        raise ValueError(f"a paired bootstrap needs at least 2 matched units, got {n}")
    d = a - b
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    boot_d = d[idx].mean(1)
    boot_r = a[idx].mean(1) / np.maximum(b[idx].mean(1), _TINY)
    return {"n": int(n), "mean_diff": float(d.mean()), "diff_ci95": _ci95(boot_d),
            "ratio": ratio_of_means(a, b), "ratio_ci95": _ci95(boot_r),
            "a_better": float((d < 0).mean())}


def clustered_bootstrap(a, b, clusters, n_boot: int = 2000, seed=0) -> dict:
    """A against B on matched units that come in clusters (e.g. several images per person),
    with a bootstrap over the clusters.

    ``a``, ``b``: 1-d arrays of the same length n, the two methods' values on each unit;
    ``clusters``: n labels (any hashable numpy can sort: person names, ids), the cluster of
    each unit; at least 2 clusters. ``seed``: an int or a numpy Generator.

    Each of ``n_boot`` resamples draws K clusters with replacement out of the K clusters
    (sorted by label); every image of a drawn cluster goes into the resample, as many times
    as the cluster was drawn. Of the resample's units U*, the statistics are

        mean difference  sum_{U*} (a_i - b_i) / |U*|,     ratio  sum_{U*} a_i / sum_{U*} b_i

    (image-weighted: a cluster with more images weighs more). Returns ``n``, ``n_clusters``,
    ``mean_diff`` = mean(a - b) over all units with ``diff_ci95``, ``ratio`` = mean(a) /
    mean(b) with ``ratio_ci95`` (2.5 and 97.5 percentiles over the resamples) and
    ``a_better`` (the share of units with a_i < b_i).

    When the clusters differ, the interval is wider than :func:`paired_bootstrap`'s over the
    units, which treats the images of one person as independent. With clusters of equal
    size, the clusters are drawn as ``default_rng(seed).integers(0, K, size=(n_boot, K))``,
    the draws :func:`paired_bootstrap` makes over K cluster means.
    """
    a, b = _pair_arrays(a, b)
    labels = np.asarray(clusters)
    if labels.ndim != 1 or len(labels) != len(a):
        raise ValueError(f"clusters must give one label per unit: {len(a)} units, "
                         f"clusters of shape {labels.shape}")
    names, inverse, times = _cluster_draws(labels, n_boot, seed, "bootstrap")
    k = len(names)
    count = np.bincount(inverse, minlength=k).astype(np.float64)
    sum_a = np.bincount(inverse, weights=a, minlength=k)
    sum_b = np.bincount(inverse, weights=b, minlength=k)
    n_star, a_star, b_star = times @ count, times @ sum_a, times @ sum_b
    boot_d = (a_star - b_star) / n_star
    boot_r = (a_star / n_star) / np.maximum(b_star / n_star, _TINY)
    d = a - b
    return {"n": int(len(a)), "n_clusters": int(k), "mean_diff": float(d.mean()),
            "diff_ci95": _ci95(boot_d), "ratio": ratio_of_means(a, b),
            "ratio_ci95": _ci95(boot_r), "a_better": float((d < 0).mean())}


def clustered_mean(values, clusters, n_boot: int = 2000, seed=0) -> dict:
    """The mean of ``values`` (one per unit, e.g. per image) with a bootstrap 95% interval
    over ``clusters`` (one label per unit; at least 2 clusters): each resample draws the K
    clusters with replacement and takes the image-weighted mean of the drawn units, as
    :func:`clustered_bootstrap` does. Returns ``mean``, ``ci95``, ``n``, ``n_clusters`` and
    ``cluster_means`` (label -> mean of its units, labels sorted)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    labels = np.asarray(clusters)
    if labels.ndim != 1 or len(labels) != len(v):
        raise ValueError(f"clusters must give one label per unit: {len(v)} units, "
                         f"clusters of shape {labels.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("clustered_mean: the values must be finite")
    names, inverse, times = _cluster_draws(labels, n_boot, seed, "interval")
    k = len(names)
    count = np.bincount(inverse, minlength=k).astype(np.float64)
    total = np.bincount(inverse, weights=v, minlength=k)
    boot = (times @ total) / (times @ count)
    return {"mean": float(v.mean()), "ci95": _ci95(boot), "n": int(len(v)),
            "n_clusters": int(k),
            "cluster_means": {str(n): float(t / c) for n, t, c in zip(names, total, count)}}


def t_interval(values, level: float = 0.95) -> list[float]:
    """The Student-t interval of the mean of ``values`` (n >= 2 independent repeats, e.g. one
    per training seed):

        mean +- t_{(1 + level) / 2, n - 1} * s / sqrt(n),   s the sample standard deviation
        (ddof=1).

    Returns ``[low, high]``.
    """
    from scipy.stats import t

    v = np.asarray(values, dtype=np.float64).ravel()
    if len(v) < 2:
        raise ValueError(f"a t interval needs at least 2 values, got {len(v)}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    half = float(t.ppf(0.5 + level / 2.0, len(v) - 1)) * v.std(ddof=1) / np.sqrt(len(v))
    return [float(v.mean() - half), float(v.mean() + half)]


def lagged_correlation(truth, measured, max_lag: int = 3) -> dict:
    """Pearson r of ``truth[t]`` and ``measured[t + lag]`` for every lag in
    ``[-max_lag, max_lag]`` (frames; a positive lag: ``measured`` follows ``truth``), over the
    frames where both are finite (NaN marks a missing measurement). Returns ``r_by_lag``
    (lag -> r, None where fewer than 3 pairs or either side is constant), ``best_lag`` (the lag
    of the largest r), ``r_best``, ``r_at_0`` and ``n`` (the pairs at lag 0)."""
    a = np.asarray(truth, np.float64).ravel()
    b = np.asarray(measured, np.float64).ravel()
    if len(a) != len(b):
        raise ValueError(f"lagged_correlation: {len(a)} truth values against {len(b)} measured")
    if max_lag < 0:
        raise ValueError(f"max_lag must be >= 0, got {max_lag}")
    by_lag: dict = {}
    for lag in range(-max_lag, max_lag + 1):
        x = a[max(0, -lag):len(a) - max(0, lag)]
        y = b[max(0, lag):len(b) - max(0, -lag)]
        ok = np.isfinite(x) & np.isfinite(y)
        x, y = x[ok], y[ok]
        by_lag[lag] = None if len(x) < 3 or x.std() == 0 or y.std() == 0 \
            else float(np.corrcoef(x, y)[0, 1])
    valid = {k: v for k, v in by_lag.items() if v is not None}
    best = max(valid, key=lambda k: (valid[k], -abs(k))) if valid else None
    n0 = int((np.isfinite(a) & np.isfinite(b)).sum())
    return {"r_by_lag": {str(k): v for k, v in by_lag.items()}, "best_lag": best,
            "r_best": valid.get(best) if best is not None else None,
            "r_at_0": by_lag[0], "n": n0}
