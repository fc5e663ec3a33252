"""The secrets of a compose deployment, made by its `credentials` container on first start.

Each container gets a volume of its own holding only its own secrets: the MongoDB image its
accounts (read through its *_FILE variables), the Zenoh router its configuration and the
dictionary of every identity's password, and each service its Zenoh password, the MongoDB URL
and, for the API and the HMI, the token and the PIN. A value given in the environment (a
`.env` file next to compose.yaml) wins; otherwise what the volume already holds is kept, and
only what is missing is generated. compose.yaml mounts the volumes where these paths say.
"""
from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from urllib.parse import quote

from services.runtime import access

MONGO_UID = 999        # the mongo image's `mongodb` user: its entrypoint reads the *_FILE secrets as it
SERVICE_UID = 10001    # the `hrc` user of deploy/Dockerfile
ROUTER_DIR = "/etc/zenoh/hrc"           # the router's volume in its container
SERVICE_DIR = "/run/hrc/credentials"    # each service's (and MongoDB's) volume in its container
ROUTER_LISTEN = "tcp/[::]:7447"
MONGO_HOST = "mongo:27017"
API_TOKEN, HMI_PIN, MONGO_URL = "api-token", "hmi-pin", "mongo-url"
# MongoDB's files: name -> (variable that overrides it, default or None to generate)
MONGO_SECRETS = {
    "root_username": ("MONGO_INITDB_ROOT_USERNAME", "root"),
    "root_password": ("MONGO_INITDB_ROOT_PASSWORD", None),
    "app_username": ("MONGO_APP_USERNAME", "coworkcell"),
    "app_password": ("MONGO_APP_PASSWORD", None),
}


def _owner(uid: int) -> tuple[int, int] | None:
    return (uid, uid) if os.geteuid() == 0 else None  # chown needs root; a test run keeps its own user


def _own_folders(top: Path, uid: int) -> None:
    """The folders of a volume (mode 0700) belong to its container's user, who must enter them."""
    if _owner(uid):
        for folder, _, _ in os.walk(top):
            os.chown(folder, uid, uid)


def _secret(path: Path, given: str | None, make, uid: int) -> str:
    """The value of a secret file: `given` if set, else the file's, else make(); written
    (mode 0600, owned by `uid`) when it changed."""
    value = (given or "").strip() or access.read_secret(path) or make()
    if access.read_secret(path) != value:
        access.write_secret(path, value, _owner(uid))
    return value


def compose_credentials(out: Path, environ: dict[str, str], roster: access.Roster) -> list[str]:
    """Fill the volumes mounted under `out` (out/mongo, out/router, out/<identity>); returns
    what to tell the operator."""
    out = Path(out)
    generated = not (out / "mongo" / "app_password").exists()
    mongo = {name: _secret(out / "mongo" / name, environ.get(var),
                           (lambda d=default: d) if default else access.new_password, MONGO_UID)
             for name, (var, default) in MONGO_SECRETS.items()}
    _own_folders(out / "mongo", MONGO_UID)
    user, password = (quote(mongo[k], safe="") for k in ("app_username", "app_password"))
    url = f"mongodb://{user}:{password}@{MONGO_HOST}/?authSource=admin"
    lines = []
    for identity in access.identities(roster):
        home = out / identity
        _secret(access.password_file(home, identity), None, access.new_password, SERVICE_UID)
        _secret(home / MONGO_URL, url, None, SERVICE_UID)
        if identity == "api":
            _secret(home / API_TOKEN, environ.get("HRC_API_TOKEN"), access.new_password, SERVICE_UID)
            lines.append(f"API token (write endpoints): docker compose exec api cat {SERVICE_DIR}/{API_TOKEN}")
        if identity.startswith("hmi-"):
            _secret(home / HMI_PIN, environ.get("HRC_HMI_PIN"), lambda: f"{secrets.randbelow(10**6):06d}",
                    SERVICE_UID)
            lines.append(f"HMI PIN of {identity.removeprefix('hmi-')}: docker compose exec "
                         f"{'hmi' if identity == access.hmi_identity(roster.humans[0]) else identity} "
                         f"cat {SERVICE_DIR}/{HMI_PIN}")
        _own_folders(home, SERVICE_UID)
    # The router: every identity's password, and its configuration generated from the access table.
    router = out / "router"
    passwords = {i: access.read_secret(access.password_file(out / i, i)) for i in access.identities(roster)}
    access.write_secret(router / access.DICTIONARY, "".join(f"{i}:{p}\n" for i, p in passwords.items()))
    config = access.router_config(roster, [ROUTER_LISTEN], f"{ROUTER_DIR}/{access.DICTIONARY}")
    access.write_secret(router / "router.json5", json.dumps(config, indent=2) + "\n")
    lines.append(f"Zenoh clients outside compose: user `operator`, password in volume credentials-operator "
                 f"(docker compose run --rm --no-deps experiment cat {SERVICE_DIR}/zenoh/operator)")
    head = "generated on first start" if generated else "kept from the first start (a .env value replaces one)"
    return [f"coworkcell credentials {head}, one volume per container:", *("  " + line for line in lines)]
