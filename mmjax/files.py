"""Files a run or a command writes: atomically, so a kill never leaves half a file behind; and what
a folder of them weighs."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any, Iterable, Sequence


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to a temporary file beside ``path`` and rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:  # newline="": the text's line ends as given (CSV's \r\n)
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def folder_bytes(path: str | os.PathLike) -> int:
    """The bytes of every file under ``path``, sub-folders included."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def write_json(path: str | os.PathLike, data: Any) -> Path:
    return write_text(path, json.dumps(data, indent=2) + "\n")


def csv_text(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


def write_csv(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    return write_text(path, csv_text(header, rows))


def write_records(path: str | os.PathLike, records: Sequence[dict]) -> Path:
    """Dicts with the same keys as a CSV table (the first one's keys are the header)."""
    header = list(records[0])
    return write_csv(path, header, ([r[k] for k in header] for r in records))
