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
    encode,
)
# --- end CAN bus layer ---
