"""The one content digest of the project: SHA-256, as lowercase hex.

Run ids, resumable checkpoints' config hashes, imported curves' ids and the checks that a file is
unchanged all hash through here, so every side (the agent, the store, the tests) means the same
thing by "the same content". Each caller still builds its own text (its JSON form is part of its
identity contract); this module only digests it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def sha256_hex(data: str | bytes) -> str:
    """The SHA-256 of `data` (a str is hashed as its UTF-8 bytes)."""
    return hashlib.sha256(data.encode() if isinstance(data, str) else data).hexdigest()


def file_sha256(*paths: Path | str) -> str:
    """The SHA-256 of the files' bytes, read in order as one stream (a missing file is an error)."""
    digest = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()
