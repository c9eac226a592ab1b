"""The wheelchair's emulated flash: named blobs that survive a restart (``--state-dir``), or RAM only.

Two stores behind one small interface (:class:`Flash`):

* :class:`DirectoryFlash` keeps each blob as a file in a directory. A write goes to ``NAME.tmp`` and is then
  renamed over ``NAME`` (``os.replace`` is atomic on POSIX), so a crash mid-write leaves the old contents
  whole, as a flash driver that writes a new page before erasing the old one would. Appends are plain
  appends; a torn last line is for the reader to detect (telemetry skips it).
* :class:`RamFlash` holds the blobs in a dict: a wheelchair run without ``--state-dir`` forgets everything.

Names are plain file names (letters, digits, ``-``, ``_``, ``.``); anything else is refused, so no name can
escape the directory.
"""

from __future__ import annotations

import os
import re
from abc import ABC, abstractmethod
from pathlib import Path

from firmware_sim.errors import FirmwareError

_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class FlashError(FirmwareError):
    """The state directory cannot be used (not a directory, not writable) or a blob name is invalid."""


def _check(name: str) -> str:
    if not _NAME.match(name) or name in (".", ".."):
        raise FlashError(f"flash blob name {name!r} is not a plain file name")
    return name


class Flash(ABC):
    """Named blobs; ``read`` returns ``None`` for a blob never written (or deleted)."""

    @abstractmethod
    def read(self, name: str) -> bytes | None: ...

    @abstractmethod
    def write(self, name: str, data: bytes) -> None:
        """Replace the blob atomically."""

    @abstractmethod
    def append(self, name: str, data: bytes) -> None: ...

    @abstractmethod
    def delete(self, name: str) -> None: ...

    @property
    @abstractmethod
    def persistent(self) -> bool:
        """Whether the blobs outlive this process."""


class RamFlash(Flash):
    """Blobs in memory only."""

    def __init__(self) -> None:
        self._blobs: dict[str, bytes] = {}

    def read(self, name: str) -> bytes | None:
        return self._blobs.get(_check(name))

    def write(self, name: str, data: bytes) -> None:
        self._blobs[_check(name)] = bytes(data)

    def append(self, name: str, data: bytes) -> None:
        self._blobs[_check(name)] = self._blobs.get(name, b"") + bytes(data)

    def delete(self, name: str) -> None:
        self._blobs.pop(_check(name), None)

    @property
    def persistent(self) -> bool:
        return False


class DirectoryFlash(Flash):
    """Blobs as files in ``root`` (created if missing)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FlashError(f"--state-dir {str(self.root)!r} cannot be created: {exc.strerror or exc}") from None
        if not self.root.is_dir():
            raise FlashError(f"--state-dir {str(self.root)!r} is not a directory")
        if not os.access(self.root, os.W_OK):
            raise FlashError(f"--state-dir {str(self.root)!r} is not writable")

    def _path(self, name: str) -> Path:
        return self.root / _check(name)

    def read(self, name: str) -> bytes | None:
        path = self._path(name)
        try:
            return path.read_bytes()
        except FileNotFoundError:
            return None

    def write(self, name: str, data: bytes) -> None:
        path = self._path(name)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    def append(self, name: str, data: bytes) -> None:
        with open(self._path(name), "ab") as fh:
            fh.write(data)

    def delete(self, name: str) -> None:
        try:
            self._path(name).unlink()
        except FileNotFoundError:
            pass

    @property
    def persistent(self) -> bool:
        return True
