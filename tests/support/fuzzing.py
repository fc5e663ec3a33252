"""Malformed inputs shared by the fuzz tests: odd JSON values and mutations of valid messages."""
from __future__ import annotations

import json
import random

WEIRD = [None, True, -1, 1e308, "", "x" * 300, [], {}, [1, "a", None], {"$oid": "zz"}, float("nan")]
# Not JSON at all, not UTF-8, nested past any parser's patience, the wrong shape.
GARBAGE = [b"not json", b"\xff\xfe\x00", b"[" * 100_000, json.dumps(["wrong", "type"]).encode()]


def mutate(rng: random.Random, msg):
    """A copy of msg with one field removed, replaced by a WEIRD value, added under an unknown
    name, or (a sub-document) mutated in turn."""
    msg = json.loads(json.dumps(msg))
    if not isinstance(msg, dict) or not msg:
        return rng.choice(WEIRD)
    key = rng.choice(list(msg))
    action = rng.randrange(4)
    if action == 0:
        del msg[key]
    elif action == 1:
        msg[key] = rng.choice(WEIRD)
    elif action == 2:
        msg[f"unknown_{rng.randrange(100)}"] = rng.choice(WEIRD)
    else:
        msg[key] = mutate(rng, msg[key]) if isinstance(msg[key], dict) else rng.choice(WEIRD)
    return msg
