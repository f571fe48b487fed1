"""Files replaced in one step: a state file written by a node that may be killed at any
moment holds either its old content or its new one, never a part."""
from __future__ import annotations

import json
import os
import tempfile


def write_json(path: str, doc, indent: int | None = None) -> None:
    """Write ``doc`` as JSON to ``path`` through a temporary file in the same folder and
    ``os.replace`` (atomic on POSIX)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{os.path.basename(path)}-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh, indent=indent)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
