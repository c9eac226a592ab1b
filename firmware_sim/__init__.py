"""``firmware_sim`` — the emulated wheelchair: ARM firmware on the rtos kernel, a CAN bus, nodes, plant."""

# --- CAN bus layer (frames.py, bus.py, bus_timing.py, canlog.py, errors.py) ---
from firmware_sim.bus import (
    BusConfig,
    BusCounters,
    BusLoad,
    CanBus,
    FrameLoad,
    Interface,
    NodePort,
    PortCounters,
    RxFrame,
    socketcan_unavailable,
)
from firmware_sim.bus_timing import Stuffing
from firmware_sim.errors import (
    BusConfigError,
    BusError,
    BusUnavailableError,
    FirmwareError,
    FrameError,
    SenderError,
    SignalError,
    E2EError,
    SignalRangeError,
    UnknownFrameError,
)
from firmware_sim.frames import (
    CoprocState,
    Frame,
    Node,
    NodeNumber,
    NodeState,
    Phase,
    ResetAction,
    StepDirection,
    StepperFault,
    StepperState,
    StopCause,
    decode,
    e2e_crc,
    encode,
    with_e2e,
)
# --- end CAN bus layer ---

# --- the wheelchair (nodes, plant, firmware, bootloader): imported on first use, so that the CAN layer above
# stays light for bench tools that only need frames and the bus ---
_LAZY = {
    "Wheelchair": "firmware_sim.wheelchair",
    "WheelchairConfig": "firmware_sim.config",
    "load_exercise": "firmware_sim.config",
    "Plant": "firmware_sim.plant",
    "EnvKind": "firmware_sim.plant",
    "Bootloader": "firmware_sim.bootloader",
    "DirectoryFlash": "firmware_sim.flash",
    "RamFlash": "firmware_sim.flash",
    "Firmware": "firmware_sim.firmware",
    "summarise": "firmware_sim.summary",
    "ExitCode": "firmware_sim.outcome",
    "OnStop": "firmware_sim.wheelchair",
    "EnableLine": "firmware_sim.enable_line",
    "BusMonitor": "firmware_sim.bus_monitor",
}


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'firmware_sim' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)
