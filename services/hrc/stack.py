"""What `hrc up` runs: the Zenoh router, the embedded docstore and every service, each as
the same command its compose.yaml container runs (`python -m services.<name>`), and each as
its own identity on the bus (one HMI per human agent)."""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from services.runtime.access import hmi_identity
from services.runtime.config import REPO_ROOT, RuntimeConfig

# Services started by `hrc up`, in start order; each is `python -m services.<name>`.
SERVICES: tuple[str, ...] = ("api", "statistics", "dispatcher", "task_manager", "executor", "hmi", "planner")

DOCSTORE_BIN = REPO_ROOT / "deploy" / "docstore" / "bin" / "docstore"
# The store is written behind the dispatch path (results from the task manager's journal, run
# state coalesced), so its writes yield the CPU to the services that time the cell: on two
# cores, at equal priority and with every core its Go runtime's, they made the dispatch latency
# vary by a half from run to run (bench/bench_dispatch.py). It runs at a lower priority, on at
# most half the cores (GOMAXPROCS, unless set).
DOCSTORE_NICE = 10


def docstore_cores() -> str:
    return os.environ.get("GOMAXPROCS") or str(max(1, (os.cpu_count() or 2) // 2))


@dataclass
class Component:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    infra: bool = False           # router/docstore: started first, checked by port
    port: tuple[str, int] | None = None
    address_setting: str = ""     # the variable that sets that port (named when it is taken)
    nice: int = 0                 # CPU priority below the others' (it and its children)


def service_argv(name: str) -> list[str]:
    return [sys.executable, "-m", f"services.{name}"]


def _host_port(endpoint: str, default_port: int) -> tuple[str, int]:
    """'tcp/127.0.0.1:7447' or 'mongodb://host:port/...' -> (host, port)."""
    if "://" in endpoint:
        parts = urlsplit(endpoint)
        return parts.hostname or "127.0.0.1", parts.port or default_port
    host, _, port = endpoint.split("/", 1)[-1].rpartition(":")
    return host or "127.0.0.1", int(port or default_port)


def router_endpoint(cfg: RuntimeConfig) -> str:
    return (cfg.endpoints(cfg.zenoh_listen) or cfg.endpoints(cfg.zenoh_connect) or ["tcp/127.0.0.1:7447"])[0]


def alive_names(cfg: RuntimeConfig, services: tuple[str, ...] = SERVICES) -> list[str]:
    """The liveliness names (= identities) of `services`: `hmi` is one HMI per human."""
    return [n for s in services for n in ([hmi_identity(h) for h in cfg.human_list()] if s == "hmi" else [s])]


def components(cfg: RuntimeConfig, with_router: bool = True, with_docstore: bool = True,
               services: tuple[str, ...] = SERVICES, hmi_port: int = 8080) -> list[Component]:
    """The router and docstore (infrastructure) and the services; the HMI of the i-th human
    listens on hmi_port + i."""
    env = cfg.env()
    out: list[Component] = []
    if with_router:
        endpoint = router_endpoint(cfg)
        out.append(Component("router", [sys.executable, "-m", "services.hrc.main", "router"],
                             {**env, "HRC_ZENOH_LISTEN": endpoint}, infra=True,
                             port=_host_port(endpoint, 7447), address_setting="HRC_ZENOH_CONNECT"))
    if with_docstore:
        host, port = _host_port(cfg.mongo_url, 27017)
        out.append(Component("docstore", [str(DOCSTORE_BIN), "--listen", f"{host}:{port}",
                                          "--data-dir", str(Path(cfg.data_dir) / "docstore")],
                             {**env, "GOMAXPROCS": docstore_cores()}, infra=True, port=(host, port),
                             address_setting="HRC_MONGO_URL", nice=DOCSTORE_NICE))
    for name in services:
        for i, identity in enumerate(alive_names(cfg, (name,))):
            # Its own identity; an HRC_ZENOH_PASSWORD of the caller's is not inherited: each
            # service reads its password from the credentials folder.
            own = {**env, "HRC_ZENOH_USER": identity, "HRC_ZENOH_PASSWORD": ""}
            if name == "hmi":
                own.update(HRC_HMI_AGENT=cfg.human_list()[i], HRC_HMI_PORT=str(hmi_port + i))
            out.append(Component(identity, service_argv(name), own))
    return out
