"""The bus credentials of a site deployment and its routers' configurations, made by the
`credentials` one-shot of compose.site.yaml (site) and of compose.cell.yaml (cell) on first
start; later starts keep them. Everything is generated from services.runtime.access:

  site: the passwords of the site's services (api, statistics, planner) and of the operator,
        one per cell router (`cell-router-<cell>` for each cell of HRC_CELLS, handed to that
        cell's machine by the operator), and the site router's dictionary and configuration:
        each cell router may carry only what its cell's services may do, on hrc/<cell>/ only.
  cell: the passwords of the cell's services and of the operator, and the cell router's
        dictionary and configuration: it authenticates to the site router (HRC_SITE_ZENOH) as
        cell-router-<HRC_CELL> with HRC_CELL_ROUTER_PASSWORD, and lets the site link carry
        only what the site's services may do on hrc/<HRC_CELL>/.

  python credentials.py {site|cell} --out DIR      (DIR/<volume>: router, cells, <identity>)

The image's Python runs it (compose mounts it), so it imports the runtime as the services do.
A bad value exits 2 with one line on stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from pydantic import ValidationError

from services.hrc.credentials import ROUTER_DIR, ROUTER_LISTEN, SERVICE_DIR, SERVICE_UID, _own_folders, _secret
from services.runtime import access
from services.runtime.config import RuntimeConfig

SITE_SERVICES = ("api", "statistics", "planner")  # compose.site-cell.yaml, once per cell
# The site router's Zenoh id. usrpwd authenticates only the side that opens a link, so the
# cell router knows its link to the site by this id. An id is not a secret: the rights it
# gets on the cell router are only what the site's services may do there.
SITE_ROUTER_ZID = "5173"
CELLS_VOLUME = "cells"  # site: the cell routers' passwords, for the operator to hand over
_ENDPOINT = re.compile(r"^(tcp|tls|quic)/[A-Za-z0-9._:\[\]%-]+:[0-9]{1,5}$")


def cell_router_identity(cell: str) -> str:
    return f"cell-router-{cell}"


def _passwords(out: Path, names: list[str]) -> dict[str, str]:
    """Each identity's password in its own volume out/<identity> (kept once made)."""
    found = {}
    for name in names:
        found[name] = _secret(access.password_file(out / name, name), None, access.new_password, SERVICE_UID)
        _own_folders(out / name, SERVICE_UID)
    return found


def _router(out: Path, passwords: dict[str, str], config: dict) -> None:
    access.write_secret(out / "router" / access.DICTIONARY, "".join(f"{i}:{p}\n" for i, p in passwords.items()))
    access.write_secret(out / "router" / "router.json5", json.dumps(config, indent=2) + "\n")


def site(out: Path, cfg: RuntimeConfig) -> list[str]:
    roster = access.Roster.of(cfg)
    passwords = _passwords(out, [*SITE_SERVICES, access.OPERATOR])
    cell_side = [i for i in access.identities(roster) if i not in SITE_SERVICES]
    links = {}
    for cell in cfg.cell_list():
        me = cell_router_identity(cell)
        passwords[me] = _secret(access.password_file(out / CELLS_VOLUME, me), None, access.new_password, 0)
        links[me] = ({"usernames": [me]}, access.link_grants(roster, cell, cell_side))
    _router(out, passwords, access.router_config(roster, [ROUTER_LISTEN], f"{ROUTER_DIR}/{access.DICTIONARY}", links)
            | {"id": SITE_ROUTER_ZID})
    return [f"cell router passwords (HRC_CELL_ROUTER_PASSWORD of each cell machine): docker compose -f "
            f"compose.site.yaml run --rm --no-deps --entrypoint cat credentials /secrets/{CELLS_VOLUME}/zenoh/"
            f"{cell_router_identity(c)}" for c in cfg.cell_list()]


def cell(out: Path, cfg: RuntimeConfig, site_endpoint: str, router_password: str) -> list[str]:
    if not _ENDPOINT.match(site_endpoint):
        raise ValueError(f"HRC_SITE_ZENOH={site_endpoint!r} must be <tcp|tls|quic>/<host>:<port>, "
                         "e.g. tcp/192.0.2.10:7447")
    if not router_password.strip():
        raise ValueError(f"HRC_CELL_ROUTER_PASSWORD is empty: set it to the site's password of "
                         f"{cell_router_identity(cfg.cell)} (deploy/site/README.md)")
    roster = access.Roster.of(cfg)
    passwords = _passwords(out, [i for i in access.identities(roster) if i not in SITE_SERVICES])
    links = {"site-router": ({"zids": [SITE_ROUTER_ZID]},
                             access.link_grants(roster, cfg.cell, [*SITE_SERVICES, access.OPERATOR]))}
    config = access.router_config(roster, [ROUTER_LISTEN], f"{ROUTER_DIR}/{access.DICTIONARY}", links)
    config["transport"]["auth"]["usrpwd"] |= {"user": cell_router_identity(cfg.cell), "password": router_password.strip()}
    # The site router, retried for ever at 1 s, 2 s, 4 s, 4 s ... while the site link is down:
    # the cell keeps working on its own and rejoins by itself.
    config["connect"] = {"endpoints": [site_endpoint], "timeout_ms": -1, "exit_on_failure": False,
                         "retry": {"period_init_ms": 1000, "period_max_ms": 4000, "period_increase_factor": 2}}
    _router(out, passwords, config)
    return ["Zenoh clients on the cell's LAN: user `operator`, password in volume credentials-operator"]


def main(argv: list[str] | None = None, environ: dict[str, str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("machine", choices=["site", "cell"])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    environ = dict(os.environ if environ is None else environ)
    try:
        cfg = RuntimeConfig.from_env(environ)
        lines = (site(args.out, cfg) if args.machine == "site" else
                 cell(args.out, cfg, environ.get("HRC_SITE_ZENOH", ""), environ.get("HRC_CELL_ROUTER_PASSWORD", "")))
    except (ValidationError, ValueError, OSError) as exc:
        print(f"credentials: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print("\n".join([f"coworkcell {args.machine} credentials (kept after the first start):", *("  " + l for l in lines)]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
