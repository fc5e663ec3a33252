"""Charts of the statistics (paper Figs. 4–6 and plan timelines) as PNG or SVG bytes.

Uses matplotlib's object API with the Agg canvas (no pyplot global state), so it is safe to call
from a service thread.
"""
from __future__ import annotations

import io
from typing import Any, Iterable, Sequence

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from services.runtime.synergy_matrix import synergy_matrix, synergy_value  # noqa: E402
from .records import ResultTable, load_results  # noqa: E402

FORMATS = ("png", "svg")


def _render(fig: Figure, fmt: str) -> bytes:
    if fmt not in FORMATS:
        raise ValueError(f"unsupported chart format {fmt!r}; expected png or svg")
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=120, bbox_inches="tight")
    return buf.getvalue()


def _table(results: ResultTable | Iterable[dict[str, Any]]) -> ResultTable:
    return results if isinstance(results, ResultTable) else load_results(results)


def _short(name: str, agent: str | None = None) -> str:
    """Task label without the repeated agent suffix of the authors' names."""
    if agent and name.endswith("_" + agent):
        name = name[: -len(agent) - 1]
    return name.replace("_", " ")


def durations_chart(results: ResultTable | Iterable[dict[str, Any]], fmt: str = "png") -> bytes:
    """Box plots of successful execution durations per task, one panel per agent; white
    circles mark the means (paper Fig. 4)."""
    table = _table(results)
    agents = sorted(table.agents)
    if not agents:
        raise ValueError("no task results to plot")
    ok = table.success
    dur = table.duration
    panels = []
    for agent in agents:
        a = table.agents.index(agent)
        codes = sorted((c for c in range(len(table.task_name)) if table.task_agent[c] == a),
                       key=lambda c: table.task_name[c])
        data = [dur[ok & (table.task == c)] for c in codes]
        panels.append((agent, [table.task_name[c] for c in codes], data))
    widths = [max(len(p[1]), 1) for p in panels]
    fig = Figure(figsize=(max(6.0, 1.6 * sum(widths) + 1.5), 4.8))
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False,
                        gridspec_kw={"width_ratios": widths})[0]
    for ax, (agent, names, data) in zip(axes, panels):
        shown = [d if d.size else np.array([np.nan]) for d in data]
        ax.boxplot(shown, patch_artist=True, widths=0.6,
                   boxprops={"facecolor": "#9ecae1", "edgecolor": "#08519c"},
                   medianprops={"color": "#08519c", "linewidth": 1.5},
                   flierprops={"marker": ".", "markersize": 4, "markerfacecolor": "#636363"})
        means = [d.mean() if d.size else np.nan for d in data]
        ax.plot(np.arange(1, len(data) + 1), means, "o", markerfacecolor="white",
                markeredgecolor="black", markersize=8, label="mean", zorder=3)
        ax.set_xticks(np.arange(1, len(names) + 1))
        ax.set_xticklabels([f"{_short(n, agent)}\n(n={d.size})" for n, d in zip(names, data)],
                           rotation=20, ha="right", fontsize=9)
        ax.set_title(agent)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("duration [s]")
    axes[0].legend(loc="upper left", fontsize=9)
    fig.suptitle("Task durations by agent (successful executions)")
    return _render(fig, fmt)


def _other_agent(docs: list[dict[str, Any]], agent: str) -> str:
    others = sorted({d["concurrent_agent"] for d in docs if d.get("agent") == agent})
    if len(others) != 1:
        raise ValueError(f"agent {agent!r} has {len(others)} concurrent agents "
                         f"({', '.join(others) or 'none'}); pass concurrent_agent")
    return others[0]


def synergy_heatmap(docs: Iterable[dict[str, Any]], agent: str, concurrent_agent: str | None = None,
                    *, rows: Sequence[str] | None = None, cols: Sequence[str] | None = None,
                    fmt: str = "png", title: str | None = None) -> bytes:
    """Heatmap of s (rows: tasks of `agent`, columns: tasks of `concurrent_agent`), values and
    std errors written in the cells, cells without a coefficient hatched grey (paper Fig. 5)."""
    docs = list(docs)
    other = concurrent_agent or _other_agent(docs, agent)
    m = synergy_matrix(docs, agent, other, rows=rows, cols=cols)
    if not m["rows"] or not m["cols"]:
        raise ValueError(f"no synergy coefficients for {agent!r} with {other!r}")
    values = np.array([[np.nan if v is None else v for v in line] for line in m["synergy"]])
    finite = values[np.isfinite(values)]
    positive = finite[finite > 0]
    # log scale symmetric about 1: s = 0.5 and s = 2 get equally strong colours
    spread = float(np.abs(np.log(positive)).max()) if positive.size else 0.1
    spread = max(spread, 0.1)
    norm = LogNorm(vmin=np.exp(-spread), vmax=np.exp(spread), clip=True)
    n_r, n_c = values.shape
    fig = Figure(figsize=(2.0 + 1.7 * n_c, 1.6 + 0.9 * n_r))
    ax = fig.subplots()
    ax.set_facecolor("#d9d9d9")
    image = ax.imshow(np.ma.masked_invalid(values), cmap="RdBu_r", norm=norm, aspect="auto")
    cmap = image.get_cmap()
    for r in range(n_r):
        for c in range(n_c):
            v = values[r, c]
            if np.isnan(v):
                ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False,
                                                          hatch="///", edgecolor="#969696", lw=0))
                ax.text(c, r, "n/a", ha="center", va="center", fontsize=10, color="#525252")
                continue
            rgba = cmap(norm(v)) if v > 0 else cmap(0.0)
            dark = 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2] < 0.5
            se = m["std_err"][r][c]
            label = f"{v:.2f}" + (f"\n±{se:.2f}" if se is not None else "")
            ax.text(c, r, label, ha="center", va="center", fontsize=10,
                    color="white" if dark else "black")
    ax.set_xticks(range(n_c))
    ax.set_xticklabels([_short(c, other) for c in m["cols"]], rotation=25, ha="right")
    ax.set_yticks(range(n_r))
    ax.set_yticklabels([_short(r, agent) for r in m["rows"]])
    ax.set_xlabel(f"concurrent task of {other}")
    ax.set_ylabel(f"task of {agent}")
    ax.set_title(title or f"Synergy of {agent} tasks while {other} works")
    bar = fig.colorbar(image, ax=ax, label="s (>1: slower, <1: faster; log scale)")
    bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    bar.ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    return _render(fig, fmt)


def synergy_bars(docs: Iterable[dict[str, Any]], fmt: str = "png", title: str | None = None) -> bytes:
    """Grouped bars of s with ±std_err error bars, one panel per (agent, concurrent agent)
    (paper Fig. 6). Missing std errors are drawn without a bar."""
    docs = list(docs)
    pairs = sorted({(d["agent"], d["concurrent_agent"]) for d in docs})
    if not pairs:
        raise ValueError("no synergy coefficients to plot")
    fig = Figure(figsize=(11.0, 3.8 * len(pairs)))
    axes = fig.subplots(len(pairs), 1, squeeze=False)[:, 0]
    colours = matplotlib.colormaps["tab10"]
    for ax, (agent, other) in zip(axes, pairs):
        m = synergy_matrix(docs, agent, other)
        n_r, n_c = len(m["rows"]), len(m["cols"])
        width = 0.8 / n_c
        for c in range(n_c):
            x = np.arange(n_r) + (c - (n_c - 1) / 2) * width
            val = np.array([np.nan if v is None else v for v in (m["synergy"][r][c] for r in range(n_r))])
            err = np.array([np.nan if e is None else e for e in (m["std_err"][r][c] for r in range(n_r))])
            ax.bar(x, np.nan_to_num(val, nan=0.0), width, yerr=np.nan_to_num(err, nan=0.0),
                   capsize=3, color=colours(c % 10), label=_short(m["cols"][c], other),
                   error_kw={"elinewidth": 1})
        ax.axhline(1.0, color="black", lw=0.8, ls="--")
        ax.set_xticks(np.arange(n_r))
        ax.set_xticklabels([_short(r, agent) for r in m["rows"]])
        ax.set_ylabel("s ± std err")
        ax.set_title(f"{agent} tasks while {other} does …")
        ax.legend(title=f"{other} task", fontsize=8, title_fontsize=8, ncol=min(n_c, 4),
                  loc="upper left")
        ax.grid(axis="y", alpha=0.3)
        top = np.nanmax([synergy_value(d) + (d.get("std_err") or 0) for d in docs
                         if d["agent"] == agent and d["concurrent_agent"] == other])
        ax.set_ylim(min(0.0, ax.get_ylim()[0]), top * 1.25)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _render(fig, fmt)


def timeline_chart(results: ResultTable | Iterable[dict[str, Any]], recipe: str,
                   fmt: str = "png") -> bytes:
    """Gantt chart of one plan run: one lane per agent, one bar per execution (failed ones
    hatched), time from the first start of the recipe."""
    table = _table(results)
    if recipe not in table.recipes:
        raise ValueError(f"recipe {recipe!r} not found in the task results")
    code = table.recipes.index(recipe)
    idx = np.flatnonzero(table.recipe == code)
    t0 = float(table.t_start[idx].min())
    agents = sorted({table.agents[int(table.task_agent[table.task[i]])] for i in idx})
    names = sorted({table.task_name[int(table.task[i])] for i in idx})
    colours = matplotlib.colormaps["tab20"]
    colour = {n: colours(k % 20) for k, n in enumerate(names)}
    span = float(table.t_end[idx].max()) - t0
    fig = Figure(figsize=(max(10.0, min(span / 5.0, 20.0)), 1.8 + 1.0 * len(agents)))
    ax = fig.subplots()
    for i in idx:
        agent = table.agents[int(table.task_agent[table.task[i]])]
        lane = agents.index(agent)
        name = table.task_name[int(table.task[i])]
        start, width = float(table.t_start[i]) - t0, float(table.t_end[i] - table.t_start[i])
        ax.barh(lane, width, left=start, height=0.6, color=colour[name], edgecolor="black", lw=0.6,
                hatch=None if table.success[i] else "xx")
        label = _short(name, agent).replace(" box", "")
        if width >= 0.035 * span:  # label only bars wide enough to hold it
            ax.text(start + width / 2, lane, label.replace(" ", "\n", 1), ha="center", va="center",
                    fontsize=7)
    ax.set_yticks(range(len(agents)))
    ax.set_yticklabels(agents)
    ax.invert_yaxis()
    ax.set_xlabel("time from plan start [s]")
    ax.set_title(f"Plan run {recipe}")
    ax.grid(axis="x", alpha=0.3)
    handles = [Patch(facecolor=colour[n], edgecolor="black", label=n.replace("_", " ")) for n in names]
    if not table.success[idx].all():
        handles.append(Patch(facecolor="white", edgecolor="black", hatch="xx", label="failed"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=4, fontsize=8,
              frameon=False)
    return _render(fig, fmt)


STRATEGY_COLOURS = {"random": "#7f8c8d", "designed": "#2e86c1"}


def convergence_chart(conv: dict[str, Any], fmt: str = "png", title: str | None = None) -> bytes:
    """Learning campaigns (convergence.convergence's answer): the cell model's max and median std_err and
    its mean absolute error against the reference fit, against the executions so far; random grey,
    designed blue."""
    campaigns = conv.get("campaigns") or {}
    if not campaigns:
        raise ValueError("no learning campaign to plot")
    fig = Figure(figsize=(11, 4.2))
    ax, ax2 = fig.subplots(1, 2)
    labelled: set[str] = set()
    for name, c in campaigns.items():
        colour = STRATEGY_COLOURS.get(c["strategy"], "#8e44ad")
        pts = [p for p in c["curve"] if p.get("max_std_err") is not None]
        x = [p["executions"] for p in pts]
        first = c["strategy"] not in labelled
        labelled.add(c["strategy"])
        ax.plot(x, [p["max_std_err"] for p in pts], "-", color=colour, lw=1.2, alpha=0.8,
                label=f"{c['strategy']}: max" if first else None)
        ax.plot(x, [p["median_std_err"] for p in pts], "--", color=colour, lw=1.0, alpha=0.8,
                label=f"{c['strategy']}: median" if first else None)
        err = [(p["executions"], p["mae"]) for p in c["curve"] if p.get("mae") is not None]
        if err:
            ax2.plot(*zip(*err), "o-", ms=2.5, color=colour, lw=1.2, alpha=0.8,
                     label=c["strategy"] if first else None)
    for a, label in ((ax, "std_err of the synergy coefficients"), (ax2, "mean |s - s_ref| over the coefficients")):
        a.set_yscale("log")
        a.set_xlabel("task executions")
        a.set_ylabel(label)
        a.grid(alpha=0.3, which="both")
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    ax.set_title("posterior uncertainty", fontsize=9)
    ax2.set_title(f"error against the reference fit ({conv.get('reference', '')})", fontsize=9)
    fig.suptitle(title or "Learning the synergy matrix: random against designed plans", fontsize=10)
    fig.tight_layout()
    return _render(fig, fmt)
