"""Read and write mongoexport files (MongoDB extended JSON, `$oid`/`$date`).

Accepts a JSON array (mongoexport --jsonArray) or JSON lines (one document per line),
so the paper authors' exports load unchanged.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

from bson import json_util

from .files import InputFileError, read_text

_RELAXED = json_util.JSONOptions(json_mode=json_util.JSONMode.RELAXED, tz_aware=True)


class ExtJsonError(InputFileError):
    """A file that is neither a JSON array of documents nor JSON lines (or cannot be read)."""


def parse_documents(text: str, source: str = "<input>") -> list[dict[str, Any]]:
    stripped = text.strip()
    if not stripped:
        return []
    if stripped[0] == "[":
        try:
            docs = json_util.loads(stripped, json_options=_RELAXED)
        except (ValueError, TypeError) as exc:
            raise ExtJsonError(f"{source}: not valid extended JSON: {_first_line(exc)}") from None
        except RecursionError:
            raise ExtJsonError(f"{source}: nested too deeply to be a document") from None
    else:
        docs = []
        for lineno, line in enumerate(stripped.splitlines(), 1):
            if not line.strip():
                continue
            try:
                docs.append(json_util.loads(line, json_options=_RELAXED))
            except (ValueError, TypeError) as exc:
                raise ExtJsonError(f"{source}:{lineno}: not valid extended JSON: {_first_line(exc)}") from None
            except RecursionError:
                raise ExtJsonError(f"{source}:{lineno}: nested too deeply to be a document") from None
    if not isinstance(docs, list) or not all(isinstance(d, dict) for d in docs):
        raise ExtJsonError(f"{source}: expected a JSON array of objects or one object per line")
    return docs


def _first_line(exc: Exception) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0][:300]


def read_documents(path: str | Path) -> list[dict[str, Any]]:
    try:
        text = read_text(path)
    except InputFileError as exc:
        raise ExtJsonError(str(exc)) from None
    return parse_documents(text, str(path))


def dumps_documents(docs: Iterable[dict[str, Any]]) -> str:
    """mongoexport --jsonArray style, one document per element, stable key order."""
    items = [json_util.dumps(d, json_options=_RELAXED) for d in docs]
    return "[" + ",\n".join(items) + "]\n"


def write_documents(path: str | Path, docs: Iterable[dict[str, Any]]) -> None:
    Path(path).write_text(dumps_documents(docs), encoding="utf-8")


def to_plain(doc: Any) -> Any:
    """A document as plain JSON types (ObjectId -> str, datetime -> ISO string)."""
    return json.loads(json_util.dumps(doc, json_options=_RELAXED), object_hook=_unwrap)


def _unwrap(obj: dict[str, Any]) -> Any:
    if len(obj) == 1:
        if "$oid" in obj:
            return obj["$oid"]
        if "$date" in obj and isinstance(obj["$date"], str):
            return obj["$date"]
    return obj
