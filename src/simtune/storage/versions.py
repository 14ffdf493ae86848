"""Which studies this simtune continues, decided by the library version that wrote them.

Every study records the simtune version that created it (`StudyHeader.versions["simtune"]`).
Before an optimizer is rebuilt from a stored configuration, :func:`readable_config` compares
that version with :data:`OLDEST_READABLE`: a study written by an older simtune is refused with a
message naming its version, one written by this line of versions is read as stored. When a
release changes what a stored configuration means (a default, a key), it raises
`OLDEST_READABLE`, or keeps it and converts the configurations of the older versions here,
keyed by their version; never by which keys a configuration happens to hold.

The pre-release 0.1.0 changed its defaults several times without a version change, so no
version-keyed conversion can tell what one of its stored configurations meant: its studies are
refused. Their trials stay readable without an optimizer (`simtune study export`).
"""

from __future__ import annotations

import re
from typing import Any

from simtune.errors import ReplayError
from simtune.storage.records import StudyHeader

#: The oldest simtune whose studies this one continues (rebuilds and replays).
OLDEST_READABLE = "0.2.0.dev0"

# PEP 440's release, pre-release and dev parts (what simtune's versions use).
_VERSION = re.compile(r"(\d+)\.(\d+)\.(\d+)(?:(a|b|rc)(\d+))?(?:\.dev(\d+))?(?:\+[\w.]+)?")
_PRE = {"a": 0, "b": 1, "rc": 2}


def version_key(version: str) -> tuple[int, ...] | None:
    """`version` as a tuple that sorts as PEP 440 does (None: not a version of this form).

    `0.2.0.dev0 < 0.2.0a1 < 0.2.0rc1 < 0.2.0 < 0.2.1`; a local part (`+...`) is ignored.
    """
    match = _VERSION.fullmatch(version.strip()) if isinstance(version, str) else None
    if match is None:
        return None
    major, minor, micro, pre, pre_number, dev = match.groups()
    if pre is not None:
        pre_rank = (_PRE[pre], int(pre_number))
    else:  # a dev release of the final version comes before its pre-releases
        pre_rank = (-1, 0) if dev is not None else (3, 0)
    dev_rank = (0, int(dev)) if dev is not None else (1, 0)
    return (int(major), int(minor), int(micro), *pre_rank, *dev_rank)


def readable_config(header: StudyHeader) -> dict[str, Any]:
    """The study's stored configuration as this simtune reads it (x0 and the keywords).

    Raises:
        ReplayError: the study was written by a simtune older than :data:`OLDEST_READABLE`
            (or records no readable version); the message names the version and what to do.
    """
    from simtune import __version__

    written = header.versions.get("simtune")
    key = version_key(written) if isinstance(written, str) else None
    oldest = version_key(OLDEST_READABLE)
    assert oldest is not None
    if key is None or key < oldest:
        shown = f"simtune {written}" if isinstance(written, str) else "an unknown simtune version"
        raise ReplayError(
            f"study {header.name!r} was written by {shown}; this simtune ({__version__}) "
            f"continues only studies written by simtune {OLDEST_READABLE} or later, because "
            "what an older stored configuration means cannot be told from its version (the "
            "pre-release 0.1.0 changed defaults without a version change). Its trials can "
            f"still be read with `simtune study export {header.name}`; to continue tuning, "
            "create a new study (for example starting at the best theta of the export)."
        )
    return dict(header.config)
