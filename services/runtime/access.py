"""Identities on the bus: who may publish, subscribe, serve, query or watch which key.

Every service authenticates to the Zenoh router as its own identity (a Zenoh user with its own
password) and the router lets each identity do exactly what GRANTS lists (default deny). The
Python router (`hrc router`) and the compose router (eclipse/zenoh) both run the configuration
`router_config` builds from this one table, so they enforce the same rules.

Keys are relative to hrc/<cell>/ and hold for every cell. `{robot}` and `{human}` stand for
each robot and each human agent of the cell (HRC_ROBOTS, HRC_HUMANS); an identity named with
`{human}` exists once per human, and `{me}` is the identity itself.
"""
from __future__ import annotations

import itertools
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PUBLISH, SUBSCRIBE, SERVE, QUERY, TOKEN, WATCH = "publish", "subscribe", "serve", "query", "token", "watch"
ROUTE = "route"  # a router-to-router link: pass on the other side's declarations (link_grants)

# What the router checks for each verb: (Zenoh ACL message, flow). Ingress is what the
# identity sends to the router, egress what the router forwards to it.
VERB_MESSAGES: dict[str, tuple[tuple[str, str], ...]] = {
    PUBLISH: (("put", "ingress"),),
    SUBSCRIBE: (("declare_subscriber", "ingress"), ("put", "egress")),
    SERVE: (("declare_queryable", "ingress"), ("query", "egress"), ("reply", "ingress")),
    QUERY: (("query", "ingress"), ("reply", "egress")),
    TOKEN: (("liveliness_token", "ingress"),),
    WATCH: (("liveliness_query", "ingress"), ("declare_liveliness_subscriber", "ingress"),
            ("liveliness_token", "egress"), ("reply", "egress")),
    # Routers propagate their clients' declarations with the clients' key-expressions (such as
    # hrc/*/results/stored), broader than one cell's keys. A declaration carries no data: what
    # then flows on the link (puts, queries, replies, tokens) is still checked key by key.
    ROUTE: tuple((message, flow) for message in ("declare_subscriber", "declare_queryable",
                                                 "declare_liveliness_subscriber") for flow in ("ingress", "egress")),
}

# Every identity: its own liveliness token, the notices of what it rejected, and who is alive
# (`hrc status`, the compose healthchecks).
EVERYONE: tuple[tuple[str, str], ...] = ((TOKEN, "alive/{me}"), (PUBLISH, "errors/{me}"), (WATCH, "alive/*"))

# The table. Only the task manager publishes stored results, only the dispatcher sends task
# requests, the executor answers its robots' goals (and the simulated humans' the HMIs forward),
# each HMI only its own human's goals.
GRANTS: dict[str, tuple[tuple[str, str], ...]] = {
    "dispatcher": (
        (SERVE, "dispatcher/plan"), (SERVE, "dispatcher/command"),
        (PUBLISH, "task/*/request"), (SUBSCRIBE, "task/*/feedback"), (SUBSCRIBE, "results/stored"),
        (PUBLISH, "executor/*/cancel"), (PUBLISH, "agent/*/idle"), (PUBLISH, "plan/*/event"),
    ),
    "task_manager": (
        (SUBSCRIBE, "task/*/request"), (PUBLISH, "task/*/feedback"),
        (PUBLISH, "executor/*/goal"), (PUBLISH, "executor/*/cancel"), (SUBSCRIBE, "executor/*/result"),
        (PUBLISH, "results/stored"),
    ),
    "executor": (
        (SUBSCRIBE, "executor/{robot}/goal"), (SUBSCRIBE, "executor/{robot}/cancel"),
        (PUBLISH, "executor/{robot}/progress"), (PUBLISH, "executor/{robot}/result"),
        (SUBSCRIBE, "sim/{human}/goal"), (SUBSCRIBE, "sim/{human}/cancel"),
        (PUBLISH, "sim/{human}/progress"), (PUBLISH, "sim/{human}/result"),
        (SUBSCRIBE, "agent/{robot}/idle"), (SUBSCRIBE, "agent/{human}/idle"),
        (SERVE, "executor/render"),
    ),
    "hmi-{human}": (
        (SUBSCRIBE, "executor/{human}/goal"), (SUBSCRIBE, "executor/{human}/cancel"),
        (PUBLISH, "executor/{human}/progress"), (PUBLISH, "executor/{human}/result"),
        (PUBLISH, "hmi/{human}/event"), (SUBSCRIBE, "hmi/{human}/event"), (SUBSCRIBE, "plan/*/event"),
        # simulation mode: the human's goals go to the simulated human
        (PUBLISH, "sim/{human}/goal"), (PUBLISH, "sim/{human}/cancel"),
        (SUBSCRIBE, "sim/{human}/progress"), (SUBSCRIBE, "sim/{human}/result"),
    ),
    "statistics": (
        (SUBSCRIBE, "results/stored"), (SERVE, "statistics/recompute"), (SERVE, "statistics/chart"),
        (PUBLISH, "statistics/updated"),
    ),
    "planner": (
        (SERVE, "planner/solve"), (SUBSCRIBE, "plan/*/event"), (QUERY, "dispatcher/command"),
    ),
    "api": (
        (QUERY, "dispatcher/plan"), (QUERY, "dispatcher/command"), (QUERY, "planner/solve"),
        (QUERY, "statistics/recompute"), (QUERY, "statistics/chart"), (QUERY, "executor/render"),
        (SUBSCRIBE, "statistics/updated"),
    ),
    # The command line and other tools of the people running the cell (`hrc status`,
    # `hrc experiment`, `hrc plan solve --dispatch`): ask and watch, never act as a service.
    "operator": (
        (QUERY, "dispatcher/plan"), (QUERY, "dispatcher/command"), (QUERY, "planner/solve"),
        (QUERY, "statistics/recompute"), (QUERY, "statistics/chart"), (QUERY, "executor/render"),
        (SUBSCRIBE, "plan/*/event"), (SUBSCRIBE, "statistics/updated"), (SUBSCRIBE, "errors/*"),
        (SUBSCRIBE, "executor/*/progress"),
    ),
    # The audit of a chaos campaign (`hrc chaos`): what the executors reported and what the
    # task manager acknowledged, to tell a result lost on the way from one never made; acts on nothing.
    "auditor": (
        (SUBSCRIBE, "executor/*/result"), (SUBSCRIBE, "task/*/feedback"),
    ),
}

OPERATOR = "operator"
AUDITOR = "auditor"
DICTIONARY = "zenoh-users.txt"  # the router's user:password lines
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,128}$")  # no ':' (the dictionary's separator), no key wildcards


@dataclass(frozen=True)
class Roster:
    """The agents of a cell, which the identities' keys name (HRC_ROBOTS, HRC_HUMANS)."""

    robots: tuple[str, ...]
    humans: tuple[str, ...]

    def __post_init__(self) -> None:
        for agent in (*self.robots, *self.humans):
            if not _NAME.match(agent):
                raise ValueError(f"agent name {agent!r}: use letters, digits, '_', '.', '-' only")

    @classmethod
    def of(cls, cfg) -> "Roster":
        return cls(tuple(cfg.robot_list()), tuple(cfg.human_list()))


def hmi_identity(human: str) -> str:
    return f"hmi-{human}"


def grants(roster: Roster) -> dict[str, list[tuple[str, str]]]:
    """identity -> [(verb, full key-expression)], every placeholder expanded."""
    out: dict[str, list[tuple[str, str]]] = {}
    for name, table in GRANTS.items():
        for bound in ([{"human": h} for h in roster.humans] if "{human}" in name else [{}]):
            me = name.format(**bound)
            keys = out.setdefault(me, [])
            for verb, key in (*table, *EVERYONE):
                for k in _expand(key, roster, {**bound, "me": me}):
                    if (verb, k) not in keys:
                        keys.append((verb, k))
    return out


def _expand(key: str, roster: Roster, bound: dict[str, str]) -> list[str]:
    free = [p for p in ("robot", "human") if "{" + p + "}" in key and p not in bound]
    choices = [roster.robots if p == "robot" else roster.humans for p in free]
    return [f"hrc/*/{key.format(**bound, **dict(zip(free, combo)))}" for combo in itertools.product(*choices)]


def identities(roster: Roster) -> list[str]:
    return list(grants(roster))


def allowed(roster: Roster, identity: str, verb: str, key: str) -> bool:
    """Whether the table lets `identity` do `verb` on the concrete `key` (hrc/<cell>/…)."""
    return any(v == verb and _matches(pattern, key) for v, pattern in grants(roster).get(identity, ()))


def who_may(roster: Roster, verb: str, key: str) -> list[str]:
    return [i for i in identities(roster) if allowed(roster, i, verb, key)]


def _matches(pattern: str, key: str) -> bool:
    """A key-expression with `*` (one chunk) matching a concrete key."""
    p, k = pattern.split("/"), key.split("/")
    return len(p) == len(k) and all(a == "*" or a == b for a, b in zip(p, k))


# -- the router's configuration -------------------------------------------------------

def link_grants(roster: Roster, cell: str, behind: list[str]) -> list[tuple[str, str]]:
    """What a router-to-router link may carry: what the identities behind the other router
    may do, on one cell's keys only (a cell router cannot speak for another cell)."""
    table = grants(roster)
    keys = [(verb, f"hrc/{cell}/{key.removeprefix('hrc/*/')}") for identity in behind for verb, key in table[identity]]
    return [*dict.fromkeys(keys), (ROUTE, "hrc/**")]


def acl_config(roster: Roster, links: dict[str, tuple[dict[str, list[str]], list[tuple[str, str]]]] | None = None
               ) -> dict[str, Any]:
    """The router's `access_control`: one subject and one policy per identity (by Zenoh
    user name) and per router link in `links` (id -> (subject attributes, link_grants)), one
    rule per identity, message and flow with its keys; everything else denied."""
    rules, subjects, policies = [], [], []
    entries = [(identity, {"usernames": [identity]}, keys) for identity, keys in grants(roster).items()]
    for identity, subject, keys in entries + [(name, subject, keys) for name, (subject, keys) in (links or {}).items()]:
        by_message: dict[tuple[str, str], list[str]] = {}
        for verb, key in keys:
            for message, flow in VERB_MESSAGES[verb]:
                by_message.setdefault((message, flow), [])
                if key not in by_message[(message, flow)]:
                    by_message[(message, flow)].append(key)
        ids = []
        for (message, flow), key_exprs in by_message.items():
            ids.append(f"{identity}/{message}/{flow}")
            rules.append({"id": ids[-1], "permission": "allow", "messages": [message], "flows": [flow],
                          "key_exprs": key_exprs})
        subjects.append({"id": identity, **subject})
        policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(roster: Roster, listen: list[str], dictionary_file: str,
                  links: dict[str, tuple[dict[str, list[str]], list[tuple[str, str]]]] | None = None) -> dict[str, Any]:
    """The whole router configuration: listeners, no scouting, user/password authentication
    against `dictionary_file`, and the access control of the table (and of `links`)."""
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        # Clients name the router's endpoint; multicast scouting would let anything on the
        # LAN discover the cell.
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
        "access_control": acl_config(roster, links),
    }


# -- credentials ----------------------------------------------------------------------

def write_secret(path: Path, value: str, owner: tuple[int, int] | None = None) -> None:
    """Write a secret file with mode 0600 (atomically: never a half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, value.encode())
        if owner is not None:
            os.fchown(fd, *owner)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def read_secret(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        return None


def new_password() -> str:
    return secrets.token_urlsafe(24)  # letters, digits, '-', '_': safe in the dictionary and in URLs


def password_file(credentials_dir: Path, identity: str) -> Path:
    return Path(credentials_dir) / "zenoh" / identity


def ensure_credentials(credentials_dir: Path, roster: Roster) -> Path:
    """Each identity's password (created on first use, kept after) and the router's dictionary
    of the roster's identities, all mode 0600 under a 0700 folder; returns the dictionary."""
    base = Path(credentials_dir)
    base.mkdir(parents=True, exist_ok=True, mode=0o700)
    lines = []
    for identity in identities(roster):
        path = password_file(base, identity)
        password = read_secret(path)
        if not password:
            password = new_password()
            write_secret(path, password)
        lines.append(f"{identity}:{password}\n")
    dictionary = base / DICTIONARY
    if read_secret(dictionary) != "".join(lines).strip():
        write_secret(dictionary, "".join(lines))
    return dictionary


def client_auth(credentials_dir: Path, identity: str, password: str = "") -> dict[str, str] | None:
    """The usrpwd block a client sends: its password, else the one in the credentials folder;
    None (no authentication) when it has neither."""
    password = password or read_secret(password_file(credentials_dir, identity)) or ""
    return {"user": identity, "password": password} if password else None
