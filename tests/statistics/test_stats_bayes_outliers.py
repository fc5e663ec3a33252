"""Method bayes (posterior under the authors' prior) and the isolation-forest switch."""
import numpy as np
import pytest

from services.statistics import fit
from services.statistics.regression import solve_bayes


def key(d):
    return d["agent"], d["agent_skill"], d["concurrent_agent"], d["concurrent_skill"]


@pytest.fixture(scope="module")
def bayes(results):
    return {key(d): d for d in fit(results, "bayes").task_synergies}


def test_bayes_close_to_published(bayes, published_synergies):
    assert set(bayes) == set(published_synergies)
    errors = [abs(bayes[k]["synergy"] - ref["dynamic_risk"]) for k, ref in published_synergies.items()]
    print(f"bayes MAE vs published: {np.mean(errors):.4f} (max {np.max(errors):.4f})")
    assert np.mean(errors) <= 0.01
    for k, ref in published_synergies.items():
        assert bayes[k]["counter"] == ref["counter"]
        assert bayes[k]["synergy"] > 0
        assert bayes[k]["std_err"] > 0


def test_bayes_std_close_to_published(bayes, published_synergies):
    errors = [abs(bayes[k]["std_err"] - ref["std_err"]) for k, ref in published_synergies.items()]
    assert np.mean(errors) <= 0.02


def test_bayes_deterministic(results, bayes):
    again = {key(d): d for d in fit(results, "bayes").task_synergies}
    assert again == bayes


def test_bayes_posterior_against_grid():
    # one coefficient: the posterior mean by brute-force quadrature must match the sampler
    rng = np.random.default_rng(5)
    x = rng.uniform(1, 3, 12)
    y = 1.3 * x + rng.normal(0, 0.4, 12)
    ata, aty, yty, n = np.array([[x @ x]]), np.array([x @ y]), float(y @ y), 12
    grid = np.linspace(0.5, 2.5, 200001)
    rss = yty - 2 * grid * aty[0] + grid ** 2 * ata[0, 0]
    logp = -(n - 1) / 2 * np.log(rss) - np.log(grid) ** 2 / (2 * 0.25) - np.log(grid)
    w = np.exp(logp - logp.max())
    mean = (w * grid).sum() / w.sum()
    std = np.sqrt((w * (grid - mean) ** 2).sum() / w.sum())
    got = solve_bayes(ata, aty, yty, n, seed=1)
    assert got.value[0] == pytest.approx(mean, abs=2e-3)
    assert got.std_err[0] == pytest.approx(std, rel=0.03)


def test_outliers_off_by_default_and_deterministic(results):
    default = fit(results, "paper").task_synergies
    off = fit(results, "paper", outliers=False).task_synergies
    on1 = fit(results, "paper", outliers=True, seed=7).task_synergies
    on2 = fit(results, "paper", outliers=True, seed=7).task_synergies
    assert default == off
    assert on1 == on2
    assert on1 != off
    # same counters where both have a coefficient (counters do not depend on the fit)
    off_by = {key(d): d for d in off}
    changed = 0
    for d in on1:
        assert d["counter"] == off_by[key(d)]["counter"]
        changed += d["synergy"] != off_by[key(d)]["synergy"]
    assert changed > len(on1) // 2


def test_rate_and_robust_take_outlier_removal(results):
    # IsolationForest on each execution's work at a first fit, deterministic per seed; it changes the fit
    for method in ("rate", "robust"):
        off = fit(results, method).task_synergies
        on = fit(results, method, outliers=True, seed=3).task_synergies
        assert on == fit(results, method, outliers=True, seed=3).task_synergies
        assert [d["synergy"] for d in on] != [d["synergy"] for d in off]
        assert all(d["synergy"] > 0 for d in on)


def test_unknown_method(results):
    with pytest.raises(ValueError, match="unknown method"):
        fit(results, "magic")
