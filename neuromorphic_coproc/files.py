"""Reading a file a user named (an image, a key, a profile) without ever blocking or reading without bound.

The chip package imports nothing of the project's environments, so it cannot use ``envs.config``'s loader for
user files; this is the same rule for its own three kinds of input: a regular file only (a directory, FIFO,
device or socket is refused, checked on the descriptor opened non-blocking, so a FIFO swapped in after a check
cannot hang a read) and at most ``max_bytes``. Failures are one :class:`UserFileError` line.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from neuromorphic_coproc.errors import CoprocError

#: Largest image, key or profile a user may hand in (the dock link carries at most 64 MiB).
MAX_FILE_BYTES = 64 << 20
#: Largest profile YAML or key file.
MAX_SMALL_BYTES = 1 << 20


def shown(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (``…`` marks the cut, the closing quote or bracket kept), so a
    hostile value keeps its error on one readable line (the chip side's twin of ``envs.config.shown``: this
    package may not import envs)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 2] + "…" + text[-1]


class UserFileError(CoprocError, ValueError):
    """A named file cannot be used: missing, not a regular file, too large, unreadable."""


def read_regular_file(path: str | Path, what: str, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of the regular file ``path`` (``what`` names it in the message), at most ``max_bytes``."""
    name = str(path)
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise UserFileError(f"{what} {name!r} does not exist") from None
    except IsADirectoryError:
        raise UserFileError(f"{what} {name!r} is a directory, not a file") from None
    except OSError as exc:
        raise UserFileError(f"{what} {name!r} cannot be read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise UserFileError(f"{what} {name!r} is a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise UserFileError(f"{what} {name!r} is not a regular file (a FIFO, device or socket); give a file")
        if st.st_size > max_bytes:
            raise UserFileError(f"{what} {name!r} is {st.st_size} bytes, more than the {max_bytes} allowed")
        data = bytearray()
        while chunk := os.read(fd, 1 << 20):
            data += chunk
            if len(data) > max_bytes:
                raise UserFileError(f"{what} {name!r} is more than the {max_bytes} bytes allowed")
        return bytes(data)
    except OSError as exc:
        raise UserFileError(f"{what} {name!r} cannot be read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
