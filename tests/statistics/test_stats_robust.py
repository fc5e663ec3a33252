"""Method robust (the cell model): planted rate-process factors recovered on dirty data, a posterior
for each, documents that follow schemas/cell_model.schema.json, a warm refit equal to a cold one."""
import time

import numpy as np
import pytest

from services.runtime import schemas
from services.runtime.collections.cell_model import unpack_floats
from services.statistics import fit, random_cell, simulate
from services.statistics.cell_model import CONTEXT_OFFSETS, RESIDUAL_LEVELS, fit_tasks, weighted_quantiles
from services.statistics.synergy import table_pairs


def held_out_cell(seed: int, outliers: float, n_agents: int = 2, compose: str = "multiply"):
    """Another cell's names, 2 % failures, 25 % idle gaps, `outliers` of executions 3-5x longer,
    three and four tasks per agent, slowdowns 0.8-2.5 (the issue's dirty data)."""
    names = ["welder", "fitter", "agv"][:n_agents]
    return random_cell(seed=seed, n_agents=n_agents, n_tasks=[3, 4, 3][:n_agents], s_range=(0.8, 2.5), agents=names,
                       work_cv=0.05, fail_prob=0.02, gap_prob=0.25, outlier_prob=outliers, outlier_factor=(3.0, 5.0),
                       compose=compose)


def relative_errors(cell, docs) -> dict[tuple, float]:
    return {(d["agent"], d["agent_skill"], d["concurrent_agent"], d["concurrent_skill"]):
            d["synergy"] / cell.slowdown[(d["agent"], d["agent_skill"], d["concurrent_agent"], d["concurrent_skill"])] - 1
            for d in docs}


@pytest.mark.parametrize("seed", [0, 1])
def test_robust_recovers_the_planted_factors_despite_gross_outliers(seed):
    dirty = held_out_cell(seed, outliers=0.02)
    sim = simulate(dirty, 300, plan_length=8, seed=seed + 100)
    assert (~sim.success).mean() > 0.01
    table = sim.table()
    robust = relative_errors(dirty, fit(table, "robust").task_synergies)
    rate = relative_errors(dirty, fit(table, "rate").task_synergies)
    assert set(robust) == set(dirty.slowdown)
    worst, worst_rate = max(map(abs, robust.values())), max(map(abs, rate.values()))
    clean = held_out_cell(seed, outliers=0.0)
    clean_errors = relative_errors(clean, fit(simulate(clean, 300, plan_length=8, seed=seed + 100).table(),
                                              "robust").task_synergies)
    worst_clean = max(map(abs, clean_errors.values()))
    print(f"seed {seed}: robust worst {worst:.4f} with 2 % gross outliers ({worst_clean:.4f} without); "
          f"plain rate worst {worst_rate:.4f}")
    assert worst < 0.10
    assert worst_clean < 0.03
    assert worst_rate > 2 * worst  # the plain likelihood is pulled by the outliers


def test_robust_with_three_agents():
    cell = held_out_cell(5, outliers=0.02, n_agents=3, compose="multiply")
    sim = simulate(cell, 300, plan_length=8, seed=6)
    errors = relative_errors(cell, fit(sim.table(), "robust").task_synergies)
    assert set(errors) == set(cell.slowdown)
    assert max(map(abs, errors.values())) < 0.10


def test_documents_carry_nominal_spread_and_posterior():
    cell = held_out_cell(2, outliers=0.02)
    sim = simulate(cell, 200, plan_length=8, seed=3)
    res = fit(sim.table(), "robust")
    assert len(res.cell_model) == sum(len(t) for t in cell.work.values())
    for d in res.cell_model:
        schemas.validate("cell_model", {**d, "results": len(sim), "updated": time.time()})
        assert d["nominal"] == pytest.approx(cell.work[d["agent"]][d["name"]], rel=0.03)
        assert d["nominal_sd"] > 0 and d["spread"] > 0 and 0 < d["outlier_share"] < 0.2
        n = 1 + 4 * len(d["synergies"])  # log W, then the log s of each synergy's four phase pairs
        cov = np.array(d["posterior"]["cov"]).reshape(n, n)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        mean = np.array(d["posterior"]["mean"])
        assert np.exp(mean[0]) == pytest.approx(d["nominal"])
        assert 0 < d["phase_split"] < d["nominal"]
        for k, s in enumerate(d["synergies"]):
            cells = mean[1 + 4 * k:5 + 4 * k]
            assert s["phases"] == pytest.approx(list(np.exp(cells)))
            assert s["synergy"] == pytest.approx(np.exp(cells.mean())) and s["std_err"] > 0 and s["counter"] > 0
            # no phase in this process matters: the four stay together
            assert max(s["phases"]) / min(s["phases"]) < 1.15
    # the gross outliers are the ones the wide part took
    assert sum(d["outliers"] for d in res.cell_model) > 0
    # task_synergies in the authors' shape, the same values
    by_key = {(d["agent"], d["name"]): d for d in res.cell_model}
    for s in res.task_synergies:
        inner = [x for x in by_key[(s["agent"], s["agent_skill"])]["synergies"]
                 if (x["concurrent_agent"], x["concurrent_skill"]) == (s["concurrent_agent"], s["concurrent_skill"])]
        assert inner[0]["synergy"] == s["synergy"]


def test_a_task_never_seen_alone_is_known_by_its_product():
    """Without idle time of the other agent W and s trade off; the posterior says so by their correlation
    (negative between log W and log s) instead of claiming either."""
    cell = random_cell(seed=4, n_agents=2, n_tasks=3, gap_prob=0.0, fail_prob=0.0)
    sim = simulate(cell, 150, plan_length=8, seed=5)
    docs = fit(sim.table(), "robust").cell_model
    correlations = []
    for d in docs:
        n = 1 + 4 * len(d["synergies"])
        cov = np.array(d["posterior"]["cov"]).reshape(n, n)
        sd = np.sqrt(np.diag(cov))
        correlations += list((cov[0, 1:] / (sd[0] * sd[1:])))
    assert np.mean(correlations) < -0.2


def test_the_executions_residuals_are_stored_for_the_prediction():
    # planted gross executions (2 %) need 3-5x their work: their residuals W_e - W are about 2-4 W, and
    # they are the top of the stored quantiles (each stands for 1/41 of the executions)
    cell = held_out_cell(0, outliers=0.02)
    docs = fit(simulate(cell, 300, plan_length=8, seed=100).table(), "robust").cell_model
    for d in docs:
        schemas.validate("cell_model", d)
        q = np.array(d["residuals"])
        assert q.size == RESIDUAL_LEVELS.size and (np.diff(q) >= 0).all() and d["outliers"] >= 5
        assert abs(q[q.size // 2]) < 0.1 * d["nominal"], (d["agent"], d["name"], q[q.size // 2])
        assert 1.8 * d["nominal"] < q[-1] < 4.2 * d["nominal"], (d["agent"], d["name"], q[-1], d["nominal"])
        assert d["residual_offsets"] == CONTEXT_OFFSETS.tolist() and len(d["residuals_alone"]) == q.size
        for x in d["synergies"]:
            by_offset = unpack_floats(x["residuals_by_offset"]).reshape(CONTEXT_OFFSETS.size, q.size)
            assert (np.diff(by_offset, axis=1) >= 0).all()


def test_weighted_quantiles_are_the_smallest_value_whose_weight_reaches_the_level():
    values = np.array([3.0, 1.0, 2.0, 10.0])
    q = weighted_quantiles(values, np.array([[1.0, 1.0, 1.0, 1.0], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 3.0]]))
    levels = RESIDUAL_LEVELS
    assert q[0] == pytest.approx(np.select([levels <= 0.25, levels <= 0.5, levels <= 0.75], [1.0, 2.0, 3.0], 10.0))
    assert (q[1] == 1.0).all()                                  # all the weight on one value
    assert q[2] == pytest.approx(np.where(levels <= 0.25, 3.0, 10.0))


def test_a_stop_beside_one_task_at_one_offset_is_kept_in_that_context_only():
    # the generator's executions, and then every execution of the first agent's first task that starts
    # within 1 s of the other agent's first task is stopped 8 s (as the simulated cell's protective stops)
    cell = held_out_cell(2, outliers=0.0)
    sim = simulate(cell, 300, plan_length=8, seed=7)
    docs = sim.documents()
    a, b = cell.agents
    x, risky = cell.tasks(a)[0], cell.tasks(b)[0]
    starts = {}
    for d in docs:
        starts.setdefault(d["recipe"], []).append(d)
    stopped = 0
    for recipe in starts.values():
        risky_starts = [d["t_start"] for d in recipe if d["agent"] == b and d["name"] == risky]
        for d in recipe:
            if d["agent"] == a and d["name"] == x and d["outcome"] and any(abs(t - d["t_start"]) < 1.0 for t in risky_starts):
                d["t_end"] += 8.0
                stopped += 1
    assert stopped >= 20
    doc = next(d for d in fit(docs, "robust").cell_model if (d["agent"], d["name"]) == (a, x))
    levels = RESIDUAL_LEVELS.size
    grid = np.array(doc["residual_offsets"])
    by = {s["concurrent_skill"]: unpack_floats(s["residuals_by_offset"]).reshape(grid.size, levels) for s in doc["synergies"]}
    upper = {name: table[:, -levels // 4:].mean(axis=1) for name, table in by.items()}   # each offset's upper quarter
    together, before = np.abs(grid) <= 0.5, (grid >= -4.0) & (grid <= -2.0)
    assert upper[risky][together].min() > 5.0 and upper[risky][before].max() < 2.0
    for name in by:
        if name != risky:   # beside the other tasks, started together, nothing was stopped
            assert upper[name][together].max() < 2.0, name
    # where no execution was seen (the risky task never began 8 s or more before x) a context is the
    # task's whole residuals (its CONTEXT_PRIOR_ROWS), stops included
    overall = np.array(doc["residuals"])
    assert overall[-1] > 5.0
    np.testing.assert_allclose(by[risky][grid <= -8.0], np.broadcast_to(overall, (int((grid <= -8.0).sum()), levels)),
                               atol=2e-4)


def test_warm_refit_after_new_results_equals_a_cold_fit():
    cell = held_out_cell(3, outliers=0.02)
    sim = simulate(cell, 120, plan_length=8, seed=4)
    docs = sim.documents()
    from services.statistics import load_results

    first = load_results(docs[:-5])
    warm = {first.task_key(c): f for c, f in fit_tasks(first, table_pairs(first)).items()}
    table = load_results(docs)
    refit = fit_tasks(table, table_pairs(table), warm=warm)
    cold = fit_tasks(table, table_pairs(table))
    assert refit.keys() == cold.keys()
    for code in cold:
        np.testing.assert_allclose(refit[code].synergy, cold[code].synergy, rtol=2e-3)
        assert refit[code].log_w == pytest.approx(cold[code].log_w, abs=2e-3)
        np.testing.assert_allclose(refit[code].cov, cold[code].cov, rtol=0.05, atol=1e-6)


def test_a_large_cold_fit_from_a_subsample_start_equals_the_direct_fit(monkeypatch):
    # A cold fit of more than COARSE_ROWS rows finds its MAP on a subsample and refines it on all rows:
    # it must land where the direct fit lands.
    import services.statistics.cell_model as cm

    cell = held_out_cell(4, outliers=0.02)
    table = simulate(cell, 150, plan_length=8, seed=5).table()
    pairs = table_pairs(table)
    direct = fit_tasks(table, pairs)
    monkeypatch.setattr(cm, "COARSE_ROWS", 600)
    monkeypatch.setattr(cm, "COARSE_MIN_TASK_ROWS", 50)
    assert table.success.sum() > 2 * cm.COARSE_ROWS
    coarse = fit_tasks(table, pairs)
    assert coarse.keys() == direct.keys()
    for code in direct:
        assert coarse[code].log_w == pytest.approx(direct[code].log_w, abs=1e-4)
        np.testing.assert_allclose(coarse[code].log_s, direct[code].log_s, atol=1e-3)
        np.testing.assert_allclose(coarse[code].synergy_log_var(), direct[code].synergy_log_var(), rtol=0.02)


def test_robust_on_the_authors_data(results):
    res = fit(results, "robust")
    assert len(res.task_synergies) == 32 and all(d["synergy"] > 0 for d in res.task_synergies)
    assert {d["name"] for d in res.cell_model} == {d["name"] for d in res.task_durations}
    # the authors' durations collection is the paper's, whatever the synergy method
    assert res.task_durations == fit(results, "paper").task_durations


def phase_cell_results(recipes: int, seed: int, split_a: float) -> list[dict]:
    """Results of a cell that follows the cell model's own law with phases (the planner's simulator
    is that law): the robot's task a (W 6 s) is slowed 4x by the human's c only while both are in
    their second phases, a's from split_a s on, c's from 2.5 s; nothing else interacts."""
    from services.planner.evaluator import simulate as rate_process

    rng = np.random.default_rng(seed)
    names, agents = ["a", "b", "c", "d"], ["robot", "robot", "human", "human"]
    work = np.array([6.0, 5.0, 5.0, 6.0])
    coupling = np.zeros((8, 8))
    coupling[2 * 0 + 1, 2 * 2 + 1] = 1 - 1 / 4.0   # (a after, c after)
    split = [split_a, 2.5, 2.5, 3.0]
    docs = []
    for r in range(recipes):
        tasks = np.r_[rng.integers(0, 2, 6), rng.integers(2, 4, 6)]
        sequences = [list(range(6)), list(range(6, 12))]
        release = [0.0] * 12
        release[0], release[6] = rng.uniform(0, 4, 2)
        start, end = rate_process(sequences, [[] for _ in tasks], list(work[tasks] * (1 + 0.03 * rng.standard_normal(12))),
                                  coupling.tolist(), node=tasks.tolist(), release=release,
                                  split=[split[t] for t in tasks])
        docs += [{"agent": agents[t], "name": names[t], "recipe": f"r{r}", "outcome": 1,
                  "t_start": 1.7e9 + 1e4 * r + s, "t_end": 1.7e9 + 1e4 * r + e} for t, s, e in zip(tasks, start, end)]
    return docs


def test_each_task_s_phase_split_is_chosen_where_its_behaviour_changes():
    # a is slowed only from 4.8 s into it (beside c's second phase): half its duration (3 s) puts that
    # cliff in the wrong place; the chosen split lands within a grid step of the planted one
    docs = fit(phase_cell_results(150, 0, split_a=4.8), "robust").cell_model
    a = next(d for d in docs if d["name"] == "a")
    assert abs(a["phase_split"] - 4.8) < 0.15 * 6.0, a["phase_split"]
    cells = next(s for s in a["synergies"] if s["concurrent_skill"] == "c")["phases"]
    assert cells[3] > 2.5 and max(cells[:3]) < 1.3, cells
