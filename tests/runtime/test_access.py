"""Identities on a live router (`hrc router`, the one every test uses): a client without
credentials, with a wrong password or with another service's credentials cannot publish
stored results, send task requests, answer another agent's goals, serve another service's
queries or hold its liveliness token; the owners of those keys can."""
from __future__ import annotations

import json
import queue
import time

import pytest
import zenoh

from harness import HUMANS
from services.runtime import access
from services.runtime.bus import Bus, zenoh_config
from services.runtime.config import RuntimeConfig

ROBOT, HUMAN, OTHER_HUMAN = "ur5_on_guide", HUMANS[0], HUMANS[1]
HMI, OTHER_HMI = access.hmi_identity(HUMAN), access.hmi_identity(OTHER_HUMAN)
QUIET = 0.5  # s a refused message is given to arrive before its key's owner sends one


class Watch:
    """A subscription of `identity` (the key's real consumer) recording payloads."""

    def __init__(self, bus: Bus, key: str):
        self.q: queue.Queue = queue.Queue()
        bus._session.declare_subscriber(key, lambda s: self.q.put(s.payload.to_bytes()))

    def drain(self, until: bytes, timeout: float = 10.0) -> list[bytes]:
        got, deadline = [], time.monotonic() + timeout
        while until not in got:
            got.append(self.q.get(timeout=max(0.01, deadline - time.monotonic())))
        time.sleep(QUIET)
        while not self.q.empty():
            got.append(self.q.get())
        return got


@pytest.fixture
def sessions(cfg):
    """sessions(identity) -> that identity's session; sessions(identity, 2) a second one (a
    session's own publications reach its own subscribers without the router)."""
    opened: dict[tuple[str, int], Bus] = {}

    def as_(identity: str, n: int = 1) -> Bus:
        if (identity, n) not in opened:
            opened[(identity, n)] = Bus(cfg, identity)
        return opened[(identity, n)]

    yield as_
    for b in opened.values():
        b.close()


def only_the_owner_gets_through(sessions, consumer: str, owner: str, key: str, intruders: list[str]) -> None:
    watch = Watch(sessions(consumer), key)
    time.sleep(0.3)  # the subscription reaches the router
    for intruder in intruders:
        sessions(intruder, 2 if intruder == consumer else 1)._session.put(key, f"forged by {intruder}".encode())
    time.sleep(QUIET)
    sessions(owner)._session.put(key, b"from the owner")
    assert watch.drain(b"from the owner") == [b"from the owner"], f"{key}: an intruder got through"


def test_no_credentials_or_a_wrong_password_cannot_connect(cfg, bus_env):
    anonymous = cfg.model_copy(update={"credentials_dir": "/nonexistent"})
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(anonymous, "task_manager"))  # no password: no authentication
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(cfg.model_copy(update={"zenoh_password": "guessed"}), "task_manager"))
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(cfg.model_copy(update={"zenoh_password": "x"}), "intruder"))  # unknown user
    with pytest.raises(zenoh.ZError) as exc:
        Bus(anonymous, "dispatcher")
    assert "refused identity 'dispatcher'" in str(exc.value)


def test_only_the_task_manager_publishes_stored_results(sessions, cfg):
    others = [i for i in access.identities(access.Roster.of(cfg)) if i not in ("task_manager", "statistics")]
    assert {"dispatcher", "executor", "api", HMI, "operator", "planner"} <= set(others)
    only_the_owner_gets_through(sessions, "statistics", "task_manager", f"hrc/{cfg.cell}/results/stored", others)
    # nor any other results/** key, nor a delete
    watch = Watch(sessions("statistics"), f"hrc/{cfg.cell}/results/stored")
    time.sleep(0.3)
    sessions("api")._session.delete(f"hrc/{cfg.cell}/results/stored")
    sessions("task_manager")._session.put(f"hrc/{cfg.cell}/results/stored", b"again")
    assert watch.drain(b"again") == [b"again"]


def test_only_the_dispatcher_sends_task_requests(sessions, cfg):
    for agent in (ROBOT, HUMAN):
        only_the_owner_gets_through(sessions, "task_manager", "dispatcher", f"hrc/{cfg.cell}/task/{agent}/request",
                                    ["task_manager", "executor", HMI, "api", "operator", "planner", "statistics"])


def test_executors_answer_only_their_own_agents_goals(sessions, cfg):
    # the robot's result: only the executor; the human's: only that human's HMI
    only_the_owner_gets_through(sessions, "task_manager", "executor", f"hrc/{cfg.cell}/executor/{ROBOT}/result",
                                [HMI, OTHER_HMI, "dispatcher", "operator"])
    only_the_owner_gets_through(sessions, "task_manager", HMI, f"hrc/{cfg.cell}/executor/{HUMAN}/result",
                                ["executor", OTHER_HMI, "dispatcher", "operator"])
    only_the_owner_gets_through(sessions, "task_manager", OTHER_HMI, f"hrc/{cfg.cell}/executor/{OTHER_HUMAN}/result",
                                [HMI, "executor"])
    # and another agent's goals never reach them (a wider subscription is refused whole)
    watches = {(who, agent): Watch(sessions(who), f"hrc/{cfg.cell}/executor/{agent}/goal")
               for who in ("executor", HMI) for agent in (ROBOT, HUMAN, OTHER_HUMAN)}
    wide = Watch(sessions("executor", 2), f"hrc/{cfg.cell}/executor/*/goal")
    time.sleep(0.3)
    for agent in (ROBOT, HUMAN, OTHER_HUMAN):
        sessions("task_manager")._session.put(f"hrc/{cfg.cell}/executor/{agent}/goal", agent.encode())
    assert watches[("executor", ROBOT)].drain(ROBOT.encode()) == [ROBOT.encode()]
    assert watches[(HMI, HUMAN)].drain(HUMAN.encode()) == [HUMAN.encode()]
    others = [w for (who, agent), w in watches.items() if (who, agent) not in (("executor", ROBOT), (HMI, HUMAN))]
    assert all(w.q.empty() for w in [*others, wide])


def test_only_the_owner_serves_a_query_or_holds_a_token(sessions, cfg):
    key = f"hrc/{cfg.cell}/dispatcher/plan"
    impostor = sessions("planner")._session.declare_queryable(key, lambda q: q.reply(q.key_expr, b"impostor"))
    sessions("dispatcher")._session.declare_queryable(key, lambda q: q.reply(q.key_expr, b"dispatcher"))
    time.sleep(0.3)
    replies = [r.ok.payload.to_bytes() for r in sessions("operator")._session.get(key, timeout=3) if r.ok]
    assert replies == [b"dispatcher"]
    # a query from an identity not allowed to ask gets no answer at all
    assert [r for r in sessions("executor")._session.get(key, timeout=1) if r.ok] == []
    impostor.undeclare()
    # liveliness: only the service's own token is seen
    sessions("executor")._session.liveliness().declare_token(f"hrc/{cfg.cell}/alive/task_manager")
    sessions("executor").declare_alive()
    time.sleep(0.3)
    assert sessions("operator").alive_services(1.0) == {"executor"}


def test_generated_rules_are_what_the_table_says(cfg):
    roster = access.Roster.of(cfg)
    acl = access.acl_config(roster)
    assert acl["default_permission"] == "deny"
    assert {s["id"]: s["usernames"] for s in acl["subjects"]} == {i: [i] for i in access.identities(roster)}
    publishers = {r["id"].split("/")[0] for r in acl["rules"]
                  if r["messages"] == ["put"] and r["flows"] == ["ingress"] and "hrc/*/results/stored" in r["key_exprs"]}
    assert publishers == {"task_manager"}
    requesters = {r["id"].split("/")[0] for r in acl["rules"] if r["messages"] == ["put"] and r["flows"] == ["ingress"]
                  and "hrc/*/task/*/request" in r["key_exprs"]}
    assert requesters == {"dispatcher"}
    assert access.who_may(roster, access.PUBLISH, f"hrc/c/executor/{HUMAN}/result") == [HMI]
    assert access.who_may(roster, access.PUBLISH, f"hrc/c/executor/{ROBOT}/result") == ["executor"]
    json.dumps(acl)  # what the compose router reads: plain JSON
    with pytest.raises(ValueError):
        access.Roster(robots=("r",), humans=("a:b",))
    assert RuntimeConfig(humans="a, b").human_list() == ["a", "b"]


def test_credentials_made_on_first_start_are_private_and_kept(bus_env, router, tmp_path):
    import stat
    from pathlib import Path

    made = Path(bus_env["HRC_CREDENTIALS_DIR"])  # by the session's `hrc router` at its start
    assert stat.S_IMODE(made.stat().st_mode) == 0o700
    files = [p for p in made.rglob("*") if p.is_file()]
    assert files and all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files)
    roster = access.Roster(robots=(ROBOT,), humans=(HUMAN,))
    dictionary = access.ensure_credentials(tmp_path / "c", roster)
    first = dictionary.read_text()
    assert access.ensure_credentials(tmp_path / "c", roster).read_text() == first  # kept
    more = access.ensure_credentials(tmp_path / "c", access.Roster(robots=(ROBOT,), humans=(HUMAN, OTHER_HUMAN)))
    lines = more.read_text().splitlines()
    assert set(first.splitlines()) < set(lines) and any(line.startswith(f"{OTHER_HMI}:") for line in lines)
    assert sorted(line.split(":")[0] for line in lines) == sorted(access.identities(access.Roster(
        robots=(ROBOT,), humans=(HUMAN, OTHER_HUMAN))))
