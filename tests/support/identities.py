"""Test-side bus sessions under the identities the access table gives each key, so a test
that plays several services (the task manager's goals, the simulated human's results) does so
with their credentials, on the same router rules as production."""
from __future__ import annotations

from services.runtime import access
from services.runtime.bus import Bus

# Whom a test plays when several identities may use a key: the service that does it in production.
PREFERRED = ("task_manager", "dispatcher", "executor", "statistics", "planner", "api", access.OPERATOR)


class Sessions:
    """One Bus per identity, opened on first use; close() closes them all."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.roster = access.Roster.of(cfg)
        self._buses: dict[str, Bus] = {}

    def as_(self, identity: str) -> Bus:
        if identity not in self._buses:
            self._buses[identity] = Bus(self.cfg, identity)
        return self._buses[identity]

    def identity_for(self, verb: str, key: str) -> str:
        allowed = access.who_may(self.roster, verb, key)
        assert allowed, f"no identity may {verb} {key} (services.runtime.access.GRANTS)"
        return min(allowed, key=lambda i: PREFERRED.index(i) if i in PREFERRED else len(PREFERRED))

    def for_(self, verb: str, key: str) -> Bus:
        return self.as_(self.identity_for(verb, key))

    def close(self) -> None:
        for bus in self._buses.values():
            bus.close()
        self._buses.clear()

    def __enter__(self) -> "Sessions":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
