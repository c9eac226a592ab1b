"""The ARM controller's firmware proper, one concept a module: CAN reception, the control loop, the safety
supervisor, telemetry and the exercise state machine. :mod:`firmware_sim.firmware` puts them on the kernel."""
