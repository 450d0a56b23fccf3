"""Process hygiene of multi-process runs: an exclusive ROS domain per run, Fast DDS shared memory.

Each run gets its own ``ROS_DOMAIN_ID`` (reserved with a lock file, so concurrent runs never share
one); Fast DDS leaves ``/dev/shm`` segments behind when a participant dies, which
:func:`clean_fastdds_shm` removes (like ``fastdds shm clean``).
"""

from __future__ import annotations

import contextlib
import fcntl
import glob
import os
from pathlib import Path

_LOCK_DIR = Path(os.environ.get("MAP_TESTBED_LOCK_DIR", "/tmp/map_testbed_domains"))
DOMAIN_RANGE = range(20, 102)  # safe Linux port range for Fast DDS (<= 101)


class DomainLock:
    """An exclusive ``ROS_DOMAIN_ID`` for this process (flock: freed if the process dies)."""

    def __init__(self, preferred: int | None = None) -> None:
        _LOCK_DIR.mkdir(parents=True, exist_ok=True)
        start = preferred if preferred is not None else (os.getpid() * 7) % len(DOMAIN_RANGE)
        candidates = ([preferred] if preferred is not None else
                      [DOMAIN_RANGE[(start + i) % len(DOMAIN_RANGE)]
                       for i in range(len(DOMAIN_RANGE))])
        for d in candidates:
            f = (_LOCK_DIR / f"{d}.lock").open("a+")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            self.domain_id, self._file = d, f
            return
        raise RuntimeError(f"no free ROS domain id in {DOMAIN_RANGE} (locks in {_LOCK_DIR})")

    def release(self) -> None:
        with contextlib.suppress(OSError):
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()


def clean_fastdds_shm(shm_dir: str = "/dev/shm") -> list[str]:
    """Remove Fast DDS shared-memory segments nobody uses any more (like ``fastdds shm clean``).

    A live participant holds an ``flock`` on each segment's ``*_el`` file; a segment whose lock
    can be taken belongs to a dead process, and it and its mutex are removed. Returns the
    removed file names.
    """
    removed: list[str] = []
    for el in glob.glob(os.path.join(shm_dir, "fastrtps_*_el")):
        try:
            fd = os.open(el, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue  # in use
        base = el[: -len("_el")]
        name = os.path.basename(base)
        for path in (base, el, os.path.join(shm_dir, f"sem.{name}_mutex")):
            try:
                os.unlink(path)
                removed.append(os.path.basename(path))
            except OSError:
                pass
        os.close(fd)
    # Segments whose lock file is already gone: remove them if no process maps them.
    orphans = [p for p in glob.glob(os.path.join(shm_dir, "fastrtps_*"))
               if not p.endswith("_el") and not os.path.exists(p + "_el")]
    if orphans:
        mapped = _mapped_shm_names()
        for base in orphans:
            name = os.path.basename(base)
            if name in mapped:
                continue
            for path in (base, os.path.join(shm_dir, f"sem.{name}_mutex")):
                try:
                    os.unlink(path)
                    removed.append(os.path.basename(path))
                except OSError:
                    pass
    return removed


def _mapped_shm_names() -> set[str]:
    """Names of /dev/shm files mapped by any process we can inspect."""
    names: set[str] = set()
    for maps in glob.glob("/proc/[0-9]*/maps"):
        try:
            with open(maps, encoding="utf-8", errors="replace") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        names.add(os.path.basename(line.split()[-1]))
        except OSError:
            continue
    return names
