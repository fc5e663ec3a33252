"""Configuration from environment variables (prefix HRC_), shared by every service.

Each service subclasses RuntimeConfig with its own fields; `from_env()` reads them all. A
field can also be read from a file: HRC_<NAME>_FILE (used when HRC_<NAME> is not set), so
secrets reach containers as files, never in their environment.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

REPO_ROOT = Path(__file__).resolve().parents[2]


class ConfigError(ValueError):
    """An environment variable with a value we cannot use."""


class RuntimeConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    env_prefix: ClassVar[str] = "HRC_"

    cell: str = Field("cell1", pattern=r"^[A-Za-z0-9_-]{1,64}$", description="cell id; key prefix hrc/<cell>/")
    cells: str = Field("", pattern=r"^([A-Za-z0-9_-]{1,64}(,[A-Za-z0-9_-]{1,64})*)?$",
                       description="comma-separated cells one process serves (default: just `cell`)")
    zenoh_mode: Literal["client", "peer", "router"] = "client"
    zenoh_connect: str = Field("tcp/127.0.0.1:7447", description="comma-separated endpoints to connect to")
    zenoh_listen: str = Field("", description="comma-separated endpoints to listen on")
    zenoh_user: str = Field("", pattern=r"^[A-Za-z0-9_.-]{0,128}$",
                            description="identity on the bus (Zenoh user); default: the service's own name")
    zenoh_password: str = Field("", max_length=256, description="its password; default: the credentials folder's")
    credentials_dir: str = Field("", description="folder of the bus credentials (default: <data_dir>/credentials)")
    robots: str = Field("ur5_on_guide", description="comma-separated robot agents of the cell (router access rules)")
    humans: str = Field("human_right_arm", description="comma-separated human agents, one HMI each")
    mongo_url: str = "mongodb://127.0.0.1:27017"
    mongo_db: str = Field("coworkcell", pattern=r"^[A-Za-z0-9_-]{1,63}$")
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    data_dir: Path = Path(".hrc")

    @field_validator("log_level", mode="before")
    @classmethod
    def _upper(cls, v: Any) -> Any:
        return v.upper() if isinstance(v, str) else v

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None, **overrides: Any):
        environ = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        for name in cls.model_fields:
            key = cls.env_prefix + name.upper()
            if key in environ:
                values[name] = environ[key]
            elif key + "_FILE" in environ:
                try:
                    values[name] = Path(environ[key + "_FILE"]).read_text(encoding="utf-8").strip()
                except (OSError, UnicodeDecodeError) as exc:
                    raise ConfigError(f"{key}_FILE: cannot read {environ[key + '_FILE']}: "
                                      f"{getattr(exc, 'strerror', None) or exc}") from None
        values.update(overrides)
        try:
            return cls(**values)
        except ValidationError as exc:
            err = exc.errors()[0]
            field = str(err["loc"][0]) if err["loc"] else "?"
            raise ConfigError(f"{cls.env_prefix}{field.upper()}: {err['msg']}") from None

    @property
    def mongo_where(self) -> str:
        """The store's URL without its password, for messages and logs."""
        return re.sub(r"(//[^:/@]+):[^@/]*@", r"\1:***@", self.mongo_url)

    @property
    def credentials_path(self) -> Path:
        return Path(self.credentials_dir) if self.credentials_dir else Path(self.data_dir) / "credentials"

    def robot_list(self) -> list[str]:
        return self.endpoints(self.robots)

    def human_list(self) -> list[str]:
        return self.endpoints(self.humans)

    def cell_list(self) -> list[str]:
        return [c for c in self.cells.split(",") if c] or [self.cell]

    def for_cell(self, cell: str):
        return self.model_copy(update={"cell": cell, "cells": ""})

    @staticmethod
    def endpoints(value: str) -> list[str]:
        return [e.strip() for e in value.split(",") if e.strip()]

    def env(self) -> dict[str, str]:
        """This configuration as HRC_ environment variables, for child processes (each child
        has an identity of its own: neither user nor password is passed on)."""
        return {self.env_prefix + k.upper(): str(v) for k, v in self.model_dump().items()
                if k not in ("zenoh_user", "zenoh_password")}
