"""What the compose tests share: the compose checker and readers of its normalised output."""
from __future__ import annotations

import importlib
import inspect
import re
import subprocess
from pathlib import Path

import pytest

from services.runtime.access import hmi_identity
from services.runtime.config import RuntimeConfig

REPO = Path(__file__).resolve().parents[2]
CHECKER = REPO / "deploy" / "compose-check" / "bin" / "compose-check"


def run_checker(*args: str) -> subprocess.CompletedProcess:
    if not CHECKER.exists():
        pytest.fail(f"{CHECKER} missing: run `make compose-check` (deploy/compose-check/build.sh) first")
    return subprocess.run([str(CHECKER), *args], capture_output=True, text=True, timeout=60)


def command_text(test: list[str]) -> str:
    """A healthcheck test as one shell-like string (CMD and CMD-SHELL forms alike)."""
    kind, *rest = test
    assert kind in ("CMD", "CMD-SHELL"), f"healthcheck test must be CMD or CMD-SHELL, not {kind}"
    return " ".join(rest)


def seconds(duration: str) -> float:
    """compose-go durations as marshalled: '10s', '1m0s', '1m30s', '500ms'."""
    units = {"h": 3600.0, "m": 60.0, "s": 1.0, "ms": 0.001}
    parts = re.findall(r"(\d+(?:\.\d+)?)(ms|h|m|s)", duration)
    assert parts and "".join(n + u for n, u in parts) == duration, f"unparsed duration {duration!r}"
    return sum(float(n) * units[u] for n, u in parts)


def bus_name(name: str, svc: dict) -> str:
    """The liveliness name (= bus identity) of a SERVICES entry's container: an HMI is its human's."""
    return hmi_identity(svc["environment"].get("HRC_HMI_AGENT", "human_right_arm")) if name == "hmi" else name


def assert_bus_healthcheck(health: dict | None, name: str) -> None:
    """A service's compose healthcheck asks the bus whether that service (its liveliness
    name) is alive, with room for `hrc status`'s 1.5 s wait for liveliness replies."""
    assert health and not health.get("disable"), f"{name}: no healthcheck"
    text = command_text(health["test"])
    assert re.search(rf"\bhrc status --expect {re.escape(name)}(\s|$)", text), f"{name}: healthcheck is {text!r}"
    assert seconds(health["timeout"]) >= 5
    assert seconds(health["interval"]) >= seconds(health["timeout"])


def published(svc: dict) -> list[tuple[str, int, str]]:
    return [(p.get("host_ip", ""), p["target"], p.get("published", "")) for p in svc.get("ports", [])]


def mounts(svc: dict) -> dict[str, dict]:
    return {v["target"]: v for v in svc.get("volumes", [])}


def service_config_classes(name: str) -> list[type[RuntimeConfig]]:
    """The service's own config classes (services/<name>/config.py), else the runtime's."""
    try:
        module = importlib.import_module(f"services.{name}.config")
    except ModuleNotFoundError as exc:
        if exc.name != f"services.{name}.config":
            raise
        return [RuntimeConfig]
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, RuntimeConfig) and c.__module__ == module.__name__]
    return classes or [RuntimeConfig]


# What the compose files (compose.yaml, deploy/site/) must not use, with the release that
# brought it (Compose file attributes by Compose version; what the engine must support by
# Engine version).
SERVICE_FEATURES = {
    "develop": "Compose 2.22", "post_start": "Compose 2.30", "pre_stop": "Compose 2.30", "provider": "Compose 2.36",
    "models": "Compose 2.38", "use_api_socket": "Compose 2.35", "label_file": "Compose 2.32", "gpus": "Compose 2.30",
}
HEALTHCHECK_FEATURES = {"start_interval": "Docker Engine 25"}
NETWORK_FEATURES = {"interface_name": "Docker Engine 28.1 / Compose 2.36", "gw_priority": "Docker Engine 28 / Compose 2.33",
                    "mac_address": "Docker Engine 25 / Compose 2.23", "driver_opts": "Docker Engine 26 / Compose 2.27"}
BUILD_FEATURES = {"entitlements": "Compose 2.27", "privileged": "Compose 2.27"}
TOP_FEATURES = {"models": "Compose 2.38"}


def newer_features(project: dict, text: str) -> list[str]:
    """Everything in a loaded project (and its YAML text) that Engine 24 / Compose 2.20 lack."""
    found = [f"YAML tag {tag} (Compose 2.24)" for tag in ("!reset", "!override") if tag in text]
    found += [f"top-level {k} ({v})" for k, v in TOP_FEATURES.items() if project.get(k)]
    for kind in ("configs", "secrets"):
        for name, item in (project.get(kind) or {}).items():
            for key in ("content", "environment"):
                if item.get(key):
                    found.append(f"{kind}.{name}.{key} (Compose 2.23)")
    for name, svc in project["services"].items():
        found += [f"{name}.{k} ({v})" for k, v in SERVICE_FEATURES.items() if svc.get(k)]
        found += [f"{name}.healthcheck.{k} ({v})" for k, v in HEALTHCHECK_FEATURES.items()
                  if (svc.get("healthcheck") or {}).get(k)]
        found += [f"{name}.build.{k} ({v})" for k, v in BUILD_FEATURES.items() if (svc.get("build") or {}).get(k)]
        for net, opts in (svc.get("networks") or {}).items():
            found += [f"{name}.networks.{net}.{k} ({v})" for k, v in NETWORK_FEATURES.items() if (opts or {}).get(k)]
        for v in svc.get("volumes", []):
            if (v.get("volume") or {}).get("subpath"):
                found.append(f"{name}.volumes {v['target']}: volume.subpath (Docker Engine 26 / Compose 2.23)")
            if v.get("type") == "image":
                found.append(f"{name}.volumes {v['target']}: type image (Docker Engine 28 / Compose 2.35)")
        for f in svc.get("env_file") or []:
            if isinstance(f, dict) and (f.get("required") is False or f.get("format")):
                found.append(f"{name}.env_file {f.get('path')}: required/format (Compose 2.24)")
    return found
