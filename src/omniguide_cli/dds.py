"""DDS domain ids claimed with lock files, so two graphs or test runs on one machine never share one.

An id is held while the open lock file lives (the kernel drops the lock when the process dies,
so a crashed run frees its id). Ids 1..100 keep Fast DDS's port arithmetic clear of Linux's
ephemeral port range.
"""
from __future__ import annotations

import fcntl
import tempfile
from pathlib import Path
from typing import IO

DOMAIN_IDS = range(1, 101)
LOCK_DIR = Path(tempfile.gettempdir()) / "omniguide-dds-domains"


def claim_domain_id(seed: int, ids: range = DOMAIN_IDS) -> tuple[int, IO]:
    """(domain id, open lock file) for the first id from ``seed`` on that no process holds."""
    LOCK_DIR.mkdir(exist_ok=True)
    n = len(ids)
    for k in range(n):
        domain = ids[(seed + k) % n]
        fh = open(LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return domain, fh
    raise RuntimeError(f"every DDS domain id {ids.start}..{ids.stop - 1} is held by another process")
