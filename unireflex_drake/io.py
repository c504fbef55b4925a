"""Atomic file writes (a reader never sees half a file, and an interrupted write leaves none),
append-only JSON-lines logs (an interrupted append is never read back as a record) and a file's
content digest (how records and checkpoints name the checkpoints they came from)."""

import hashlib
import json
import os
import tempfile
from functools import lru_cache
from pathlib import Path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Writes `data` to a temporary file beside `path`, then renames it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp creates 0600; a normal file respects the umask
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(path: str | Path, obj) -> Path:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def append_jsonl(path: str | Path, record) -> None:
    """Appends `record` as one JSON line and flushes it to disk (fsync): a finished record
    survives a kill of this process right after the call returns."""
    line = (json.dumps(record, allow_nan=True) + "\n").encode()
    with open(path, "ab") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def read_jsonl(path: str | Path, repair: bool = False) -> list:
    """The records of a JSON-lines file (``append_jsonl``). A last line without its newline
    is a write a kill interrupted: it is not a record (never read back as data) and, with
    `repair`, is cut off the file so that the next append starts a clean line. A damaged line
    before the last raises ValueError naming the file and line: that is not an interruption."""
    path = Path(path)
    data = path.read_bytes() if path.exists() else b""
    lines = data.split(b"\n")
    torn = lines.pop()  # b"" when the file ends with a newline
    records = []
    for number, line in enumerate(lines, 1):
        try:
            records.append(json.loads(line))
        except ValueError as error:
            raise ValueError(f"{path}: line {number} is not a JSON record ({error}); the file "
                             f"was damaged by something other than an interrupted append") from None
    if torn and repair:
        with open(path, "r+b") as f:
            f.truncate(len(data) - len(torn))
            f.flush()
            os.fsync(f.fileno())
    return records


def file_sha256(path: str | Path) -> str:
    """sha256 (hex) of a file's bytes, computed once per (path, size, mtime)."""
    stat = Path(path).stat()  # FileNotFoundError names a missing checkpoint
    return _file_sha256(str(Path(path).resolve()), stat.st_size, stat.st_mtime_ns)


@lru_cache(maxsize=None)
def _file_sha256(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
