"""One module per stored collection: each owns its collection's writes and queries (field
names, sort orders, which reads go by `_id`), and every service calls it instead of querying
the store itself. The `Store` underneath (services.runtime.store) knows only natural keys and
plain CRUD.

    task_properties  what each task is (type, agents, goal, description); key: name
    task_results     one document per executed task attempt, append-only; key: idempotency_key
    task_durations   the learned expected duration per (agent, task)
    task_synergies   the learned synergy per pair of concurrent tasks (the authors' method)
    cell_model       the robust model per (agent, task): nominal duration, spreads, synergies
    plans            computed plans; key: plan_id
    plan_runs        the dispatcher's plan runs (plan, task states, end); key: recipe
    cell_state       one document per cell: the results counter and the running plan runs
"""
from __future__ import annotations

from . import cell_model, cell_state, plan_runs, plans, task_durations, task_properties, task_results, task_synergies

__all__ = ["cell_model", "cell_state", "plan_runs", "plans", "task_durations", "task_properties", "task_results",
           "task_synergies", "EXCHANGED", "SCHEMAS"]

# The collections `hrc import` / `hrc export` exchange, in this order, each with its documents' schema.
EXCHANGED = (task_properties, task_results, task_durations, task_synergies, cell_model, plans, plan_runs)
SCHEMAS = {m.NAME: m.SCHEMA for m in EXCHANGED}
