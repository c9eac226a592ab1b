"""The exceptions of the ``firmware_sim`` package.

Everything the package raises on purpose derives from :class:`FirmwareError`, so a caller (the CLI, a test)
can catch the package's errors in one clause without also catching its own bugs. Each message is one line that
names the bad value and says what to do.

Received frames never raise into a task: the bus counts and drops malformed ones (see
:class:`firmware_sim.bus.CanBus`). The frame errors below are raised by :func:`firmware_sim.frames.encode`
(a sender's bug: bad signal values) and :func:`firmware_sim.frames.decode` (a bad frame on the wire, caught
by the bus).
"""

from __future__ import annotations

__all__ = [
    "FirmwareError",
    "FrameError",
    "UnknownFrameError",
    "FrameFormatError",
    "FrameLengthError",
    "SignalError",
    "SignalRangeError",
    "E2EError",
    "SenderError",
    "BusError",
    "BusConfigError",
    "BusUnavailableError",
]


class FirmwareError(Exception):
    """Base class of every error raised on purpose by the ``firmware_sim`` package."""


class FrameError(FirmwareError, ValueError):
    """A CAN frame cannot be encoded or decoded with the DBC."""


class UnknownFrameError(FrameError):
    """The identifier (or frame name) is not defined in ``neurehab.dbc``."""


class FrameFormatError(FrameError):
    """A frame the DBC cannot describe: an extended (29-bit) identifier, a remote frame, an error frame, CAN FD."""


class FrameLengthError(FrameError):
    """A frame's data length differs from the length its DBC message defines."""


class SignalError(FrameError):
    """A signal is missing, unknown to its frame, or not a number."""


class SignalRangeError(SignalError):
    """A signal value is NaN, infinite, or outside the [minimum, maximum] its DBC signal declares.

    ``frame`` is the :class:`~firmware_sim.frames.Frame` concerned and ``signals`` the names of the signals out
    of range; on decode, ``decoded`` holds every signal as decoded (so a safety supervisor can record them).
    """

    def __init__(self, message: str, *, frame: object = None, signals: tuple[str, ...] = (),
                 decoded: dict[str, float] | None = None) -> None:
        super().__init__(message)
        self.frame = frame
        self.signals = signals
        self.decoded = decoded if decoded is not None else {}


class E2EError(SignalRangeError):
    """A protected frame whose end-to-end CRC does not match its identifier and data (a corrupted or forged
    frame). Raised by decode like a range error, so the bus delivers the frame marked invalid (``RxFrame.error``)
    and the receivers act on it as on any invalid frame; ``decoded`` holds what the data would have said."""


class SenderError(FrameError):
    """A node tried to send a frame whose DBC sender is another node."""


class BusError(FirmwareError):
    """The CAN bus could not be opened or used."""


class BusConfigError(BusError, ValueError):
    """A bus setting cannot describe a real bus (bit rate, interface name, channel, log-file suffix)."""


class BusUnavailableError(BusError):
    """The requested python-can interface cannot be opened here (no CAN socket family, no server, no package).

    ``reason`` is the one-line explanation (tests skip with it).
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason
