"""How fast learning campaigns pin the cell model down: per campaign (the recipes `<campaign>-NNN` of
`hrc experiment learn`), the cell model refitted on its first k plans, and of its coefficients the max
and median std_err and the mean absolute error against a reference fit (a long run), against the
executions so far. The reference is, unless given, the fit of the campaign with the most plans; that
campaign's own error curve is left out (it would be measured against itself)."""
from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np


Coefficient = tuple[str, str, str, str]     # (agent, task, other agent, other task)
MAX_POINTS = 12                              # refits per campaign


def coefficients(model_docs: Iterable[Mapping[str, Any]]) -> dict[Coefficient, tuple[float, float | None]]:
    """(s, std_err) of every coefficient of cell_model documents."""
    return {(d["agent"], d["name"], s["concurrent_agent"], s["concurrent_skill"]): (s["synergy"], s.get("std_err"))
            for d in model_docs for s in d.get("synergies") or []}


def curve_point(model_docs: Iterable[Mapping[str, Any]], reference: Mapping[Coefficient, float] | None,
                executions: int, error: bool = True) -> dict[str, Any]:
    """max / median std_err over the coefficients of `reference` (or of the model itself) and their mean
    absolute error against it (one not fitted yet counts at the prior median 1, its std_err as unknown)."""
    coef = coefficients(model_docs)
    keys = list(reference) if reference else list(coef)
    se = np.array([coef[k][1] if k in coef and coef[k][1] is not None else np.nan for k in keys], dtype=float)
    known = np.isfinite(se)
    point = {"executions": int(executions), "coefficients": len(keys), "unknown": int((~known).sum()),
             "max_std_err": float(se[known].max()) if known.any() else None,
             "median_std_err": float(np.median(se[known])) if known.any() else None, "mae": None, "max_error": None}
    if reference and error:
        err = np.array([abs((coef[k][0] if k in coef else 1.0) - v) for k, v in reference.items()])
        point.update(mae=float(err.mean()), max_error=float(err.max()))
    return point


def first_reaching(curve: list[dict[str, Any]], key: str, target: float) -> int | None:
    """Index (0-based) of the first point with every coefficient known and point[key] <= target."""
    for k, point in enumerate(curve):
        if point["unknown"] == 0 and point[key] is not None and point[key] <= target:
            return k
    return None


def campaign_of(recipe: str) -> str:
    head, _, tail = recipe.rpartition("-")
    return head if head and tail.isdigit() else recipe


def strategy_of(campaign: str) -> str:
    return "designed" if "-designed" in campaign else "random"


def convergence(results: Iterable[Mapping[str, Any]], reference: str | None = None,
                points: int = MAX_POINTS) -> dict[str, Any]:
    """Curves of every campaign with at least two plans in task results: {"reference": name, "campaigns":
    {name: {"strategy", "plans", "curve": [point + "plans"]}}}. ValueError when there is none or
    `reference` is unknown."""
    from .estimate import fit

    by_recipe: dict[str, list[Mapping[str, Any]]] = {}
    for doc in results:
        by_recipe.setdefault(str(doc.get("recipe")), []).append(doc)
    by_campaign: dict[str, list[str]] = {}
    for name in by_recipe:
        by_campaign.setdefault(campaign_of(name), []).append(name)
    by_campaign = {c: sorted(r) for c, r in by_campaign.items() if len(r) >= 2}
    if not by_campaign:
        raise ValueError("no learning campaign with two plans or more in this cell")
    if reference is not None and reference not in by_campaign:
        raise ValueError(f"unknown reference campaign {reference!r}; campaigns: {', '.join(sorted(by_campaign))}")
    reference = reference or max(by_campaign, key=lambda c: (len(by_campaign[c]), c))
    ref_docs = [d for r in by_campaign[reference] for d in by_recipe[r]]
    ref = {k: v[0] for k, v in coefficients(fit(ref_docs, "robust").cell_model).items()}
    out: dict[str, Any] = {"reference": reference, "reference_plans": len(by_campaign[reference]), "campaigns": {}}
    for campaign, names in sorted(by_campaign.items()):
        ks = sorted(set(np.linspace(1, len(names), min(points, len(names))).round().astype(int).tolist()))
        curve, sofar = [], []
        for k in ks:
            sofar = [d for r in names[:k] for d in by_recipe[r]]
            model = fit(sofar, "robust").cell_model
            curve.append({**curve_point(model, ref, len(sofar), error=campaign != reference), "plans": k})
        out["campaigns"][campaign] = {"strategy": strategy_of(campaign), "plans": len(names), "curve": curve}
    return out
