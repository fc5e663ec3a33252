"""Reading the files users hand the command line (results, model, goal, plan and config files).

One reader for all of them, so every way a file can be unusable gets the same one-line answer
(InputFileError) before its content is parsed: missing, a directory, a device or a pipe (whose
read would never end), larger than any such file has reason to be (refused by its size, unread),
not UTF-8 text, empty (an empty collection is exported as `[]`). The parsers built on it also
catch nesting too deep for them.
"""
from __future__ import annotations

import codecs
import os
import stat
from pathlib import Path
from typing import Any

import yaml

# Largest input file read (bytes) unless HRC_MAX_INPUT_BYTES says otherwise: a mongoexport of a million
# task results is about 400 MB, and its Python objects take several times that in memory.
MAX_INPUT_BYTES = 512 << 20

_OTHER_ENCODINGS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
                    (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


class InputFileError(ValueError):
    """A file that cannot be read as text; the message names it and says why, in one line."""


def _size(n: int) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError


def _limit() -> int:
    """Read at each call, not at import: a bad value must be one error line of the command that
    reads a file, not a traceback of every command."""
    raw = os.environ.get("HRC_MAX_INPUT_BYTES", "")
    if not raw:
        return MAX_INPUT_BYTES
    if not raw.isdigit():
        raise InputFileError(f"HRC_MAX_INPUT_BYTES: {raw!r} is not a number of bytes")
    return int(raw)


def read_text(path: str | Path) -> str:
    """The file's text (UTF-8, a BOM allowed); InputFileError for anything else."""
    p = Path(path)
    limit = _limit()
    try:
        info = p.stat()
    except FileNotFoundError:
        raise InputFileError(f"{p}: no such file") from None
    except OSError as exc:
        raise InputFileError(f"{p}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputFileError(f"{p}: is a directory, not a file")
    if not stat.S_ISREG(info.st_mode):
        raise InputFileError(f"{p}: not a regular file (a device, pipe or socket)")
    if info.st_size > limit:
        raise InputFileError(f"{p}: {_size(info.st_size)}, larger than the {_size(limit)} this reads "
                             f"(HRC_MAX_INPUT_BYTES)")
    try:
        with open(p, "rb") as f:
            data = f.read(limit + 1)  # the file may grow between stat and read
    except OSError as exc:
        raise InputFileError(f"{p}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise InputFileError(f"{p}: larger than the {_size(limit)} this reads (HRC_MAX_INPUT_BYTES)")
    for bom, name in _OTHER_ENCODINGS:
        if data.startswith(bom):
            raise InputFileError(f"{p}: {name} text, expected UTF-8 (convert it, e.g. iconv -f {name} -t UTF-8)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputFileError(f"{p}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}, line {line}); "
                             "a binary file, or text in another encoding") from None
    if not text.strip():
        raise InputFileError(f"{p}: empty file")
    return text


# libyaml's parser: 200 times faster than PyYAML's own on a deeply nested file, which it refuses
# at a fixed depth (PyYAML's ran for seconds into a RecursionError)
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def safe_yaml(text: str) -> Any:
    """yaml.safe_load, with libyaml when installed; yaml.YAMLError or RecursionError otherwise."""
    return yaml.load(text, Loader=_YAML_LOADER)
