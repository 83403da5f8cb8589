"""pica_mi.metrics.stats (and the comparison tables of pica_mi.metrics.report), each against
a computation written out by hand on tiny data."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import t

from pica_mi.metrics.report import paired_comparison, paired_table, seed_table
from pica_mi.metrics.stats import (clustered_bootstrap, clustered_mean, match_by_name,
                                   paired_bootstrap, ratio_of_means, t_interval)


# ---------------------------------------------------------------------------- t interval
def test_t_interval_of_1_2_3():
    # mean 2, s = 1 (ddof=1), n = 3: 2 -+ t_{0.975, 2} / sqrt(3)
    half = t.ppf(0.975, 2) * 1.0 / np.sqrt(3.0)
    assert t_interval([1.0, 2.0, 3.0]) == pytest.approx([2.0 - half, 2.0 + half], rel=1e-12)
    assert t_interval([1.0, 2.0, 3.0]) == pytest.approx([2.0 - 2.4841377, 2.0 + 2.4841377],
                                                        abs=1e-6)
    half90 = t.ppf(0.95, 2) / np.sqrt(3.0)
    assert t_interval([3, 1, 2], level=0.9) == pytest.approx([2.0 - half90, 2.0 + half90])
    assert t_interval([5.0, 5.0]) == [5.0, 5.0]


def test_t_interval_refuses_one_value_and_bad_levels():
    with pytest.raises(ValueError, match="at least 2 values"):
        t_interval([1.0])
    with pytest.raises(ValueError, match="level"):
        t_interval([1.0, 2.0], level=95)


# ---------------------------------------------------------------------------- paired
def _by_hand_paired(a, b, n_boot, seed):
    """Resample by hand with the same draws the function documents."""
    n = len(a)
    idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
    diffs, ratios = [], []
    for row in idx:
        sa = sum(a[i] for i in row) / n
        sb = sum(b[i] for i in row) / n
        diffs.append(sa - sb)
        ratios.append(sa / sb)
    return np.percentile(diffs, [2.5, 97.5]), np.percentile(ratios, [2.5, 97.5])


def test_paired_bootstrap_against_a_hand_resampling():
    a = [3.0, 5.0, 4.0, 10.0]
    b = [1.0, 6.0, 4.5, 2.0]
    c = paired_bootstrap(a, b, n_boot=300, seed=7)
    assert c["n"] == 4
    assert c["mean_diff"] == pytest.approx((2.0 - 1.0 - 0.5 + 8.0) / 4)
    assert c["ratio"] == pytest.approx(22.0 / 13.5)
    assert c["a_better"] == 0.5              # images 1 and 2 of 4
    d_ci, r_ci = _by_hand_paired(a, b, 300, 7)
    assert c["diff_ci95"] == pytest.approx(d_ci, rel=1e-12)
    assert c["ratio_ci95"] == pytest.approx(r_ci, rel=1e-12)
    assert paired_bootstrap(a, b, n_boot=300, seed=7) == c           # same seed, same numbers
    assert paired_bootstrap(a, b, n_boot=300, seed=8)["diff_ci95"] != c["diff_ci95"]


def test_paired_bootstrap_constant_difference_and_errors():
    b = np.arange(10.0, 30.0)
    c = paired_bootstrap(b + 3.0, b)
    assert c["diff_ci95"] == pytest.approx([3.0, 3.0]) and c["a_better"] == 0.0
    assert c["ratio_ci95"][0] < c["ratio"] < c["ratio_ci95"][1]
    with pytest.raises(ValueError, match="at least 2"):
        paired_bootstrap([1.0], [2.0])
    with pytest.raises(ValueError, match="same units"):
        paired_bootstrap([1.0, 2.0, 3.0], [1.0, 2.0])


def test_ratio_of_means():
    assert ratio_of_means([1.0, 3.0], [2.0, 2.0]) == 1.0
    assert ratio_of_means([1.0], [0.0]) == pytest.approx(1e12)    # guarded denominator


# ---------------------------------------------------------------------------- clustered
def test_clustered_bootstrap_of_identical_images_is_the_bootstrap_of_cluster_means():
    """Every image of a person equal and every person with 3 images: resampling people is
    resampling the people's means."""
    a_c = np.array([10.0, 14.0, 9.0, 20.0, 13.0])
    b_c = np.array([11.0, 12.0, 9.5, 15.0, 14.0])
    people = np.array(["p0", "p1", "p2", "p3", "p4"])      # sorted, as the clusters are drawn
    a, b, clusters = np.repeat(a_c, 3), np.repeat(b_c, 3), np.repeat(people, 3)
    order = np.random.default_rng(1).permutation(len(a))   # the units' order does not matter
    c = clustered_bootstrap(a[order], b[order], clusters[order], n_boot=500, seed=3)
    ref = paired_bootstrap(a_c, b_c, n_boot=500, seed=3)
    assert c["n"] == 15 and c["n_clusters"] == 5
    assert c["diff_ci95"] == pytest.approx(ref["diff_ci95"], rel=1e-12)
    assert c["ratio_ci95"] == pytest.approx(ref["ratio_ci95"], rel=1e-12)
    assert c["mean_diff"] == pytest.approx(ref["mean_diff"])
    assert c["ratio"] == pytest.approx(ref["ratio"])
    assert c["a_better"] == pytest.approx(ref["a_better"])


def test_clustered_bootstrap_against_a_hand_resampling_of_unequal_clusters():
    a = np.array([1.0, 2.0, 3.0, 10.0, 4.0, 6.0])
    b = np.array([2.0, 2.0, 1.0, 5.0, 5.0, 5.0])
    clusters = ["x", "x", "y", "y", "y", "z"]               # sizes 2, 3, 1
    c = clustered_bootstrap(a, b, clusters, n_boot=200, seed=11)
    members = {0: [0, 1], 1: [2, 3, 4], 2: [5]}             # x, y, z in sorted order
    draws = np.random.default_rng(11).integers(0, 3, size=(200, 3))
    diffs, ratios = [], []
    for row in draws:
        units = [i for k in row for i in members[k]]
        diffs.append(np.mean([a[i] - b[i] for i in units]))
        ratios.append(sum(a[i] for i in units) / sum(b[i] for i in units))
    assert c["diff_ci95"] == pytest.approx(np.percentile(diffs, [2.5, 97.5]), rel=1e-12)
    assert c["ratio_ci95"] == pytest.approx(np.percentile(ratios, [2.5, 97.5]), rel=1e-12)
    assert c["mean_diff"] == pytest.approx(np.mean(a - b))
    assert c["ratio"] == pytest.approx(a.mean() / b.mean())
    assert c["a_better"] == pytest.approx(2 / 6)             # a - b = -1, 0, 2, 5, -1, 1


def test_clustered_interval_is_wider_when_people_differ():
    """Five people, 40 images each; A beats B by a lot on some people and loses on others.
    Over images the interval is narrow; over people it must take the spread of people."""
    rng = np.random.default_rng(0)
    offsets = np.array([-12.0, -6.0, 0.0, 6.0, 14.0])
    clusters = np.repeat(np.arange(5), 40)
    b = 100.0 + rng.normal(0.0, 1.0, clusters.size)
    a = b + offsets[clusters] + rng.normal(0.0, 1.0, clusters.size)
    img = paired_bootstrap(a, b, seed=0)
    per = clustered_bootstrap(a, b, clusters, seed=0)
    width = lambda ci: ci[1] - ci[0]  # noqa: E731
    assert width(per["diff_ci95"]) > 3.0 * width(img["diff_ci95"])
    assert width(per["ratio_ci95"]) > 3.0 * width(img["ratio_ci95"])
    assert per["mean_diff"] == pytest.approx(img["mean_diff"])
    assert per["diff_ci95"][0] < 0.0 < per["diff_ci95"][1]    # people disagree: no verdict


def test_clustered_bootstrap_errors():
    with pytest.raises(ValueError, match="at least 2 clusters"):
        clustered_bootstrap([1.0, 2.0], [1.0, 3.0], ["p", "p"])
    with pytest.raises(ValueError, match="one label per unit"):
        clustered_bootstrap([1.0, 2.0], [1.0, 3.0], ["p"])


# ---------------------------------------------------------------------------- matching
def test_match_by_name_pairs_records_by_name_not_order():
    a = [{"name": "c", "mse": 3.0}, {"name": "a", "mse": 1.0}, {"name": "b", "mse": 2.0}]
    b = [{"name": "a", "mse": 10.0}, {"name": "b", "mse": 20.0}, {"name": "c", "mse": 30.0}]
    x = match_by_name(a, b, "mse")
    assert x.tolist() == [[3.0, 30.0], [1.0, 10.0], [2.0, 20.0]]


def test_match_by_name_refuses_unmatched_records():
    a = [{"name": "a", "mse": 1.0}, {"name": "only_a", "mse": 2.0}]
    b = [{"name": "a", "mse": 1.5}, {"name": "only_b", "mse": 2.5}]
    with pytest.raises(ValueError, match=r"1 only in A \('only_a'\), 1 only in B \('only_b'\)"):
        match_by_name(a, b, "mse")
    with pytest.raises(ValueError, match="several records named 'a'"):
        match_by_name(a + [{"name": "a", "mse": 9.0}], b, "mse")
    with pytest.raises(ValueError, match="B has no 'mse_face' for 'a'"):
        match_by_name([{"name": "a", "mse_face": 1.0}], [{"name": "a", "mse_face": None}],
                      "mse_face")
    # not strict: the shared images with values on both sides
    loose = match_by_name(a, b + [{"name": "only_a", "mse": None}], "mse", strict=False)
    assert loose.tolist() == [[1.0, 1.5]]
    assert match_by_name([], b, "mse", strict=False).shape == (0, 2)


# ---------------------------------------------------------------------------- report blocks
def test_paired_comparison_and_its_table():
    b = [{"name": f"i{k}", "mse": 10.0 + k} for k in range(4)]
    a = [{"name": f"i{k}", "mse": 12.0 + k} for k in range(4)] + [{"name": "x", "mse": 1.0}]
    c = paired_comparison(a, b, "mse", n_boot=50)
    assert c == {"key": "mse", **paired_bootstrap([12, 13, 14, 15], [10, 11, 12, 13], n_boot=50)}
    assert paired_comparison(a[:1], b) is None
    text = paired_table([{"a": "new", "b": "old", "views": 2, **c}])
    assert text.splitlines() == [
        "| A | B | views | MSE A - B | 95% interval | MSE A / B | 95% interval | A lower on |",
        "|---|---|---|---|---|---|---|---|",
        f"| `new` | `old` | 2 | +2.00 | [+2.00, +2.00] | {54 / 46:.3f} | "
        f"[{c['ratio_ci95'][0]:.3f}, {c['ratio_ci95'][1]:.3f}] | 0% of 4 |"]
    no_by = paired_table([{"a": "p", "b": "q", **c}], "PSNR", by=())
    assert no_by.splitlines()[0].startswith("| A | B | PSNR A - B |")


def test_seed_table_row():
    c = {"a_runs": ["a0", "a1"], "b_runs": ["b0", "b1"], "views": 1, "seeds": [0, 1],
         "per_seed_diff": [-1.0, 0.5], "mean_diff": -0.25, "diff_ci95": [-9.78, 9.28],
         "ratio": 0.99, "ratio_ci95": [0.9, 1.08], "a_better_seeds": 1}
    lines = seed_table([c]).splitlines()
    assert lines[1] == "|---|---|---|---|---|---|---|---|---|---|"
    assert lines[2] == ("| `a0`, `a1` | `b0`, `b1` | 1 | 0, 1 | -1.00, +0.50 | -0.25 | "
                        "[-9.78, +9.28] | 0.990 | [0.900, 1.080] | 1 of 2 |")


def test_clustered_mean_resamples_people_not_images():
    """Equal clusters: the interval is the bootstrap of the cluster means with the same draws;
    the mean and per-cluster means are exact; one cluster is refused."""
    means = np.array([20.0, 24.0, 22.0, 30.0])
    people = np.array(["a", "b", "c", "d"])
    values = np.repeat(means, 3) + np.tile([-1.0, 0.0, 1.0], 4)
    c = clustered_mean(values, np.repeat(people, 3), n_boot=400, seed=2)
    idx = np.random.default_rng(2).integers(0, 4, size=(400, 4))
    ref = np.percentile(means[idx].mean(1), [2.5, 97.5])
    assert c["mean"] == pytest.approx(24.0) and c["n"] == 12 and c["n_clusters"] == 4
    assert c["ci95"] == pytest.approx(list(ref), rel=1e-12)
    assert c["cluster_means"] == pytest.approx({"a": 20.0, "b": 24.0, "c": 22.0, "d": 30.0})
    image_level = np.percentile(values[np.random.default_rng(2).integers(0, 12, (400, 12))]
                                .mean(1), [2.5, 97.5])
    assert c["ci95"][1] - c["ci95"][0] > image_level[1] - image_level[0]
    with pytest.raises(ValueError, match="at least 2 clusters"):
        clustered_mean([1.0, 2.0], ["a", "a"])
    with pytest.raises(ValueError, match="one label per unit"):
        clustered_mean([1.0, 2.0], ["a"])
