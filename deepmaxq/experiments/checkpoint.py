"""Atomic, checksummed checkpoints loaded with ``torch.load(weights_only=True)``.

File layout: 64 hex characters of the SHA-256 of the payload, a newline, then the payload
(a ``torch.save`` of plain python / tensors). Written to a temp file, fsynced, renamed over
``checkpoint-<step>.pt``, then the directory is fsynced: a crash or a full disk leaves the
previous checkpoint intact. The newest checkpoint that verifies is the one loaded.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
from pathlib import Path

import torch

from deepmaxq.errors import CheckpointError

_NAME = re.compile(r"^checkpoint-(\d+)\.pt$")


def save(run_dir: Path, step: int, state: dict, keep: int = 2) -> Path:
    """Write ``checkpoint-<step>.pt`` atomically (checksum line, then the torch payload; fsynced), keep the newest ``keep``."""
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    digest = hashlib.sha256(payload).hexdigest().encode()
    path = Path(run_dir) / f"checkpoint-{step}.pt"
    tmp = path.with_suffix(".pt.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(digest + b"\n" + payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise CheckpointError(f"could not write checkpoint {path}: {e.strerror or e}") from None
    fd = os.open(run_dir, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    for old in checkpoints(run_dir)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def checkpoints(run_dir: Path) -> list[Path]:
    """Checkpoint files, oldest first."""
    found = []
    for p in Path(run_dir).iterdir():
        m = _NAME.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def read(path: Path) -> dict:
    """A checkpoint's state, checksum-verified and loaded with ``weights_only=True`` (CheckpointError otherwise)."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path}: {e.strerror}") from None
    digest, sep, payload = data.partition(b"\n")
    if not sep or len(digest) != 64 or hashlib.sha256(payload).hexdigest().encode() != digest:
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated (checksum mismatch)")
    try:
        # tensors saved on a GPU load onto the CPU of a machine without one (cuda runs load on cpu there)
        where = None if torch.cuda.is_available() else "cpu"
        return torch.load(io.BytesIO(payload), weights_only=True, map_location=where)
    except Exception as e:  # a payload that verifies but does not unpickle safely
        raise CheckpointError(f"checkpoint {path} cannot be loaded safely: {e}") from None


def load_latest(run_dir: Path, with_skipped: bool = False):
    """The newest checkpoint that verifies, as ``(state, path)``; if none does, the newest
    one's error. ``with_skipped=True`` adds the newer ones that did not verify:
    ``(state, path, [(path, CheckpointError), ...])``, newest first."""
    files = checkpoints(run_dir)
    if not files:
        raise CheckpointError(f"{run_dir} holds no checkpoint")
    skipped: list = []
    for p in reversed(files):
        try:
            state = read(p)
        except CheckpointError as e:
            skipped.append((p, e))
            continue
        return (state, p, skipped) if with_skipped else (state, p)
    raise skipped[0][1]
