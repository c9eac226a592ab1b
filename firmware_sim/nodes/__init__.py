"""Hardware beside the ARM core: the stepper driver, the two cuff force sensors and the coprocessor.

Each node is driven by kernel timers (it never charges the CPU) and talks over the CAN bus as the node the
DBC names; the coprocessor also has its on-board command interface to the ARM.
"""

from firmware_sim.nodes.coproc import CoprocessorNode, CoprocFault
from firmware_sim.nodes.force import ForceSensorNode, SensorFault
from firmware_sim.nodes.stepper import DriverFault, StepperNode

__all__ = ["CoprocFault", "CoprocessorNode", "ForceSensorNode", "DriverFault", "SensorFault", "StepperNode"]
