"""Opening the wire: which python-can interface, which channel, and the bus settings (:class:`BusConfig`).

``virtual`` is opened with ``preserve_timestamps=True`` (receivers on the channel see the bus time the timing
model stamps), ``socketcan`` only where the kernel has a CAN socket family and the channel exists (otherwise
:class:`BusUnavailableError` with the one-line reason tests skip with), ``remote`` (python-can-remote, an
optional extra) on a ``ws://HOST:PORT/`` URL; any other python-can interface name is passed through with the
bit rate. :mod:`firmware_sim.bus` re-exports all of it.
"""

from __future__ import annotations

import importlib.util
import socket
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import can

from firmware_sim.bus_timing import Stuffing
from firmware_sim.canlog import check_log_path
from firmware_sim.errors import BusConfigError, BusUnavailableError
from firmware_sim.frames import default_bitrate

__all__ = [
    "DEFAULT_VIRTUAL_CHANNEL",
    "DEFAULT_SOCKETCAN_CHANNEL",
    "NO_CAN_SOCKET_REASON",
    "Interface",
    "BusConfig",
    "socketcan_unavailable",
    "remote_unavailable",
    "open_wire",
]

DEFAULT_VIRTUAL_CHANNEL = "neurehab"
DEFAULT_SOCKETCAN_CHANNEL = "vcan0"
#: Why socketcan tests skip on a kernel without CAN support.
NO_CAN_SOCKET_REASON = "this kernel has no CAN socket family (vcan0 cannot be created)"

class Interface(str, Enum):
    """The python-can interfaces this package knows how to open well (any other name is passed through)."""

    VIRTUAL = "virtual"
    SOCKETCAN = "socketcan"
    REMOTE = "remote"


@dataclass(frozen=True)
class BusConfig:
    """How to open the bus.

    ``interface`` is a python-can interface name (``virtual``, ``socketcan``, ``remote``, …). ``channel``
    defaults to ``"neurehab"`` (virtual) or ``"vcan0"`` (socketcan); ``remote`` needs the server's URL,
    ``ws://127.0.0.1:PORT/``. ``bitrate`` (bit/s, 10 000…1 000 000) defaults to the DBC's ``Baudrate``
    (500 kbit/s). ``stuffing`` picks exact or worst-case stuff bits. ``poll_us`` is the period at which frames
    from other processes are read from the wire (``None``: off on ``virtual``, 1000 µs otherwise; 0: off).
    ``log_file`` records the traffic (:mod:`firmware_sim.canlog`, format by suffix). ``rx_capacity`` and
    ``tx_capacity`` are the default RX queue depth and TX backlog of each node.
    """

    interface: str = Interface.VIRTUAL.value
    channel: str | None = None
    bitrate: int | None = None
    stuffing: Stuffing = Stuffing.EXACT
    poll_us: int | None = None
    log_file: str | Path | None = None
    rx_capacity: int = 64
    tx_capacity: int = 16

    def __post_init__(self) -> None:
        name = self.interface.value if isinstance(self.interface, Enum) else self.interface
        if not isinstance(name, str) or name not in can.VALID_INTERFACES:
            choices = ", ".join(sorted(can.VALID_INTERFACES))
            raise BusConfigError(f"--can-interface {self.interface!r} is not a python-can interface; use one of {choices}")
        object.__setattr__(self, "interface", name)
        if name == Interface.REMOTE.value and not self.channel:
            raise BusConfigError("--can-interface remote needs --can-channel ws://HOST:PORT/ (the python-can-remote server)")
        if self.bitrate is not None and (isinstance(self.bitrate, bool) or not isinstance(self.bitrate, int)
                                         or not 10_000 <= self.bitrate <= 1_000_000):
            raise BusConfigError(f"bitrate {self.bitrate!r} is not a classic CAN bit rate; give 10000..1000000 bit/s")
        if not isinstance(self.stuffing, Stuffing):
            raise BusConfigError(f"stuffing {self.stuffing!r} is not one of {[s.value for s in Stuffing]}")
        if self.poll_us is not None and (isinstance(self.poll_us, bool) or not isinstance(self.poll_us, int)
                                         or self.poll_us < 0):
            raise BusConfigError(f"poll_us {self.poll_us!r} must be an int >= 0 (0: do not read the wire)")
        for key in ("rx_capacity", "tx_capacity"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise BusConfigError(f"{key} {v!r} must be an int >= 1")
        if self.log_file is not None:
            check_log_path(self.log_file)

    @property
    def resolved_channel(self) -> str:
        """The channel actually opened."""
        if self.channel:
            return self.channel
        return DEFAULT_SOCKETCAN_CHANNEL if self.interface == Interface.SOCKETCAN.value else DEFAULT_VIRTUAL_CHANNEL

    @property
    def resolved_bitrate(self) -> int:
        """The bit rate in bit/s (the DBC's when not given)."""
        return self.bitrate if self.bitrate is not None else default_bitrate()

    @property
    def resolved_poll_us(self) -> int:
        """Wire polling period in µs; 0 means the wire is not read."""
        if self.poll_us is not None:
            return self.poll_us
        return 0 if self.interface == Interface.VIRTUAL.value else 1_000


def socketcan_unavailable(channel: str = DEFAULT_SOCKETCAN_CHANNEL) -> str | None:
    """``None`` if a socketcan bus on ``channel`` can be opened here, else the one-line reason why not."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)  # type: ignore[attr-defined]
    except (AttributeError, OSError):
        return NO_CAN_SOCKET_REASON
    s.close()
    if not Path("/sys/class/net", channel).exists():
        return (f"no CAN network interface {channel} (create it: sudo ip link add dev {channel} type vcan && "
                f"sudo ip link set up {channel})")
    return None


def remote_unavailable() -> str | None:
    """``None`` if python-can-remote is installed, else the one-line reason (it is an optional extra)."""
    if importlib.util.find_spec("can_remote") is None:
        return "python-can-remote is not installed (pip install python-can-remote)"
    return None


def open_wire(config: BusConfig) -> can.BusABC:
    """Open the python-can bus ``config`` describes; :class:`BusUnavailableError` (one line) if it cannot be."""
    name = config.interface
    channel = config.resolved_channel
    kwargs: dict[str, Any] = {}
    if name == Interface.VIRTUAL.value:
        kwargs = {"preserve_timestamps": True, "receive_own_messages": False}
    elif name == Interface.SOCKETCAN.value:
        reason = socketcan_unavailable(channel)
        if reason:
            raise BusUnavailableError(reason)
    elif name == Interface.REMOTE.value:
        reason = remote_unavailable()
        if reason:
            raise BusUnavailableError(reason)
        # Passed on to the server's bus (its own settings win): a virtual server bus keeps our timestamps.
        kwargs = {"preserve_timestamps": True}
    else:
        kwargs = {"bitrate": config.resolved_bitrate}
    try:
        return can.Bus(interface=name, channel=channel, **kwargs)
    except Exception as exc:  # python-can raises CanError, OSError, ValueError … depending on the interface
        hint = " (is the python-can-remote server running?)" if name == Interface.REMOTE.value else ""
        raise BusUnavailableError(f"cannot open CAN interface {name!r} channel {channel!r}: "
                                  f"{type(exc).__name__}: {exc}{hint}") from None
