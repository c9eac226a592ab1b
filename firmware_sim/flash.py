"""The wheelchair's emulated flash: named blobs that survive a restart (``--state-dir``), or RAM only.

Two stores behind one small interface (:class:`Flash`):

* :class:`DirectoryFlash` keeps each blob as a file in a directory. A write goes to ``NAME.tmp`` and is then
  renamed over ``NAME`` (``os.replace`` is atomic on POSIX), so a crash mid-write leaves the old contents
  whole, as a flash driver that writes a new page before erasing the old one would. An append writes at the
  end and is fsynced before it returns; a power cut during it can still leave a torn tail (a prefix of the
  appended bytes), which the owner of the blob detects and cuts off with :meth:`Flash.truncate` at the next
  boot (telemetry does, and counts it).
* :class:`RamFlash` holds the blobs in a dict: a wheelchair run without ``--state-dir`` forgets everything.

Names are plain file names (letters, digits, ``-``, ``_``, ``.``); anything else is refused, so no name can
escape the directory. A blob that is not a regular file (a directory or a FIFO put in its place) is refused
with one :class:`FlashError` line, never read blocking.
"""

from __future__ import annotations

import os
import re
import stat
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
    def read(self, name: str, offset: int = 0) -> bytes | None:
        """The blob's bytes from ``offset`` (≥ 0; past the end: ``b""``) to its end, so a reader of a log
        need not read what it has already consumed."""

    @abstractmethod
    def size(self, name: str) -> int | None:
        """The blob's length in bytes, without reading it (``None`` if absent)."""

    @abstractmethod
    def write(self, name: str, data: bytes) -> None:
        """Replace the blob atomically."""

    @abstractmethod
    def append(self, name: str, data: bytes) -> None:
        """Add ``data`` at the end (durable when it returns; a power cut during it may leave a prefix)."""

    @abstractmethod
    def truncate(self, name: str, size: int) -> None:
        """Cut the blob to its first ``size`` bytes (a torn tail after a power cut)."""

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

    def read(self, name: str, offset: int = 0) -> bytes | None:
        data = self._blobs.get(_check(name))
        return data if data is None or offset <= 0 else data[offset:]

    def size(self, name: str) -> int | None:
        data = self._blobs.get(_check(name))
        return None if data is None else len(data)

    def write(self, name: str, data: bytes) -> None:
        self._blobs[_check(name)] = bytes(data)

    def append(self, name: str, data: bytes) -> None:
        self._blobs[_check(name)] = self._blobs.get(name, b"") + bytes(data)

    def truncate(self, name: str, size: int) -> None:
        if _check(name) in self._blobs:
            self._blobs[name] = self._blobs[name][:max(0, size)]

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

    def _fail(self, name: str, exc: OSError) -> FlashError:
        if isinstance(exc, IsADirectoryError):
            why = "is a directory, not a blob: remove it"
        else:
            why = f"cannot be used: {exc.strerror or exc}"
        return FlashError(f"flash blob {name!r} in --state-dir {str(self.root)!r} {why}")

    def _not_regular(self, name: str) -> FlashError:
        return FlashError(f"flash blob {name!r} in --state-dir {str(self.root)!r} is not a regular file "
                          "(a directory, FIFO or device): remove it")

    def read(self, name: str, offset: int = 0) -> bytes | None:
        path = self._path(name)
        try:  # non-blocking: a FIFO planted in the state directory must not hang the wheelchair
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise self._fail(name, exc) from None
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise self._not_regular(name)
            with os.fdopen(fd, "rb", closefd=False) as fh:
                if offset > 0:
                    fh.seek(offset)
                return fh.read()
        except OSError as exc:
            raise self._fail(name, exc) from None
        finally:
            os.close(fd)

    def size(self, name: str) -> int | None:
        try:
            st = self._path(name).stat()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise self._fail(name, exc) from None
        if not stat.S_ISREG(st.st_mode):
            raise self._not_regular(name)
        return st.st_size

    def write(self, name: str, data: bytes) -> None:
        path = self._path(name)
        tmp = path.with_name(path.name + ".tmp")
        try:
            with open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            raise self._fail(name, exc) from None

    def append(self, name: str, data: bytes) -> None:
        self.size(name)  # refuses a directory or FIFO in its place before opening it
        try:
            with open(self._path(name), "ab") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())  # a batch acknowledged as written must survive a power cut
        except OSError as exc:
            raise self._fail(name, exc) from None

    def truncate(self, name: str, size: int) -> None:
        if self.size(name) is None:
            return
        try:
            with open(self._path(name), "r+b") as fh:
                fh.truncate(max(0, size))
                fh.flush()
                os.fsync(fh.fileno())
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise self._fail(name, exc) from None

    def delete(self, name: str) -> None:
        try:
            self._path(name).unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise self._fail(name, exc) from None

    @property
    def persistent(self) -> bool:
        return True
