"""The checkpoint file: where a print stood, written so that a crash or power cut never leaves half of it.

Written to a temporary file in the same directory, flushed to disk, then renamed over the old one
(``os.replace`` is atomic on POSIX and Windows): a reader sees the previous checkpoint or the new
one, never a torn file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from pydantic import ValidationError

from pentaslice_contracts.farm import Checkpoint


def write_checkpoint(path: Path, checkpoint: Checkpoint) -> None:
    data = checkpoint.model_dump_json().encode()
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


def read_checkpoint(path: Path) -> Checkpoint | None:
    """The checkpoint in ``path``; None when there is none (or it is not one of ours)."""
    try:
        return Checkpoint.model_validate_json(path.read_bytes())
    except (OSError, ValidationError):
        return None
