"""The JSON record every benchmark writes (``--out``): its figures plus when and where they were measured."""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
from pathlib import Path
from typing import Any


def stamp(name: str) -> dict[str, Any]:
    """The common head of a record: benchmark name, UTC date, machine (cores, load average), Python."""
    return {"benchmark": name, "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()),
            "python": platform.python_version(), "machine": platform.machine()}


def write(path: str | Path, record: dict[str, Any]) -> Path:
    """Write ``record`` as indented JSON at ``path`` (parent folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return path
