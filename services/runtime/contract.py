"""The contract between the services: every key-expression on the bus, in one table.

Each `Door` names its key template (under hrc/<cell>/, fields in braces), its kind, the schema
of its message and, for a query, of its reply and the time a caller waits. The Bus publishes,
subscribes, serves and queries only through doors (services/runtime/bus.py), validating what
it sends and what it receives, replies included. Who may use a door is the access table
(services/runtime/access.py GRANTS). The key table of schemas/KEYS.md is generated from both:
`python -m services.runtime.contract` prints it, and a test keeps the file equal.
"""
from __future__ import annotations

import re
import string
import sys
from dataclasses import dataclass

from . import access

PUT, QUERY, TOKEN = "put", "query", "liveliness token"
_FIELD = re.compile(r"\{(\w+)\}")


@dataclass(frozen=True)
class Door:
    template: str             # relative to hrc/<cell>/, e.g. "task/{agent}/request"
    kind: str                 # PUT, QUERY or TOKEN
    schema: str | None        # the message's (a query's request) schema
    reply: str | None = None  # a query's reply schema (errors are error_reply)
    timeout: float = 10.0     # seconds a caller waits for a query's reply, unless it says otherwise
    note: str = ""            # what it is for, in KEYS.md

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(_FIELD.findall(self.template))

    def key(self, cell: str, **fields: str) -> str:
        """The key-expression in `cell`; a field not given matches any value ('*')."""
        unknown = set(fields) - set(self.fields)
        if unknown:
            raise TypeError(f"{self.template} has no field {sorted(unknown)}")
        return f"hrc/{cell}/" + string.Formatter().vformat(self.template, (), _Star(fields))

    @property
    def pattern(self) -> str:
        return self.key("*")


class _Star(dict):
    def __missing__(self, name: str) -> str:
        return "*"


ALIVE = Door("alive/{service}", TOKEN, None, note="every service; `hrc status` queries `alive/*`")
ERRORS = Door("errors/{service}", PUT, "error_reply", note="a message the service rejected")
DISPATCHER_PLAN = Door("dispatcher/plan", QUERY, "plan", "plan_submit_reply", 30.0, "submit a plan")
DISPATCHER_COMMAND = Door("dispatcher/command", QUERY, "plan_command", "plan_run", 10.0,
                          "a run's status, cancel, replace (online re-planning)")
PLANNER_SOLVE = Door("planner/solve", QUERY, "planner_solve_request", "plan", 120.0,
                     "a plan for a goal (stored in `plans`); callers wait its time limit more")
PLAN_EVENT = Door("plan/{recipe}/event", PUT, "plan_event", note="a run's progress")
AGENT_IDLE = Door("agent/{agent}/idle", PUT, "agent_idle",
                  note="the agent waits (for another agent's task) or is done")
TASK_REQUEST = Door("task/{agent}/request", PUT, "task_request", note="run a task of a plan")
TASK_FEEDBACK = Door("task/{agent}/feedback", PUT, "task_feedback", note="the task's result, journaled")
EXECUTOR_GOAL = Door("executor/{agent}/goal", PUT, "executor_goal", note="the executor protocol (below)")
EXECUTOR_PROGRESS = Door("executor/{agent}/progress", PUT, "executor_progress")
EXECUTOR_RESULT = Door("executor/{agent}/result", PUT, "executor_result")
EXECUTOR_CANCEL = Door("executor/{agent}/cancel", PUT, "executor_cancel")
SIM_GOAL = Door("sim/{agent}/goal", PUT, "executor_goal", note="an HMI in simulation mode to the simulated human")
SIM_PROGRESS = Door("sim/{agent}/progress", PUT, "executor_progress", note="stamped with the simulator's clock")
SIM_RESULT = Door("sim/{agent}/result", PUT, "executor_result")
SIM_CANCEL = Door("sim/{agent}/cancel", PUT, "executor_cancel")
CELL_RENDER = Door("executor/render", QUERY, "cell_render_request", "statistics_chart_reply", 60.0,
                   "a picture of the simulated cell (PNG, base64)")
HMI_EVENT = Door("hmi/{agent}/event", PUT, "hmi_event", note="its page's Done/Problem, to the HMI's other instances")
RESULTS_STORED = Door("results/stored", PUT, "result_stored",
                      note="a result is in the store (announced once stored, again after a crash: "
                           "receivers count each idempotency key once)")
STATISTICS_RECOMPUTE = Door("statistics/recompute", QUERY, "statistics_request", "statistics_reply", 300.0,
                            "refit durations and synergies")
STATISTICS_CHART = Door("statistics/chart", QUERY, "statistics_chart_request", "statistics_chart_reply", 120.0,
                        "a chart (PNG/SVG, base64)")
STATISTICS_UPDATED = Door("statistics/updated", PUT, "statistics_updated", note="the collections changed")

DOORS: tuple[Door, ...] = tuple(v for v in list(globals().values()) if isinstance(v, Door))


@dataclass(frozen=True)
class ExecutorDoors:
    """The four doors of one side of the executor protocol."""

    goal: Door
    progress: Door
    result: Door
    cancel: Door


EXECUTOR = ExecutorDoors(EXECUTOR_GOAL, EXECUTOR_PROGRESS, EXECUTOR_RESULT, EXECUTOR_CANCEL)
SIMULATED_HUMAN = ExecutorDoors(SIM_GOAL, SIM_PROGRESS, SIM_RESULT, SIM_CANCEL)

# The verbs by which an identity sends through a door, and receives from it.
_SENDS = {PUT: access.PUBLISH, QUERY: access.QUERY, TOKEN: access.TOKEN}
_RECEIVES = {PUT: access.SUBSCRIBE, QUERY: access.SERVE, TOKEN: access.WATCH}


def _shape(template: str) -> str:
    return _FIELD.sub("*", template)


def users(door: Door, verb: str) -> list[str]:
    """The identities GRANTS lets use `door` by `verb` (the EVERYONE grants as 'every service')."""
    shape = _shape(door.template)
    tables = [*access.GRANTS.items(), ("every service", access.EVERYONE)]
    return [name for name, table in tables if any(v == verb and _shape(k) == shape for v, k in table)]


def keys_table() -> str:
    """The key table of schemas/KEYS.md."""
    rows = ["| key-expression | kind | message schema | reply schema | sent by → received by | what for |",
            "|---|---|---|---|---|---|"]
    for d in DOORS:
        key = "hrc/<cell>/" + _FIELD.sub(r"<\1>", d.template)
        reply = f"`{d.reply}` or `error_reply` (waits {d.timeout:g} s)" if d.reply else "–"
        senders = ", ".join(users(d, _SENDS[d.kind])) or "–"
        receivers = ", ".join(users(d, _RECEIVES[d.kind])) or "–"
        schema = f"`{d.schema}`" if d.schema else "–"
        rows.append(f"| `{key}` | {d.kind} | {schema} | {reply} | {senders} → {receivers} | {d.note} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    sys.stdout.write(keys_table())
