"""Every constant of the emulated wheelchair, as frozen dataclasses loaded from YAML (``envs.config``).

Times are integer microseconds (the kernel's unit) unless a name says ``_s`` or ``_ms``; forces in N.
Bad keys and values are refused with :class:`envs.config.ConfigError` naming the key, the value and the
allowed range, exactly as the environments' configs are.

The exercise (``--exercise NAME``) is a YAML file in ``firmware_sim/configs/`` (or a path) holding an
:class:`ExerciseConfig`; the rest of a :class:`WheelchairConfig` has defaults for the shoulder unit the
environments model (``envs.physics``: 1.8° motor, 1:15 gearbox, 3.5 kg arm, cuff at 0.30 m).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from envs.config import ConfigError, load_config, param

CONFIG_DIR = Path(__file__).with_name("configs")


@dataclass(frozen=True)
class SensorConfig:
    """The two cuff force sensor nodes (top and bottom): sampling, ADC and noise.

    A sample is ``counts = round(clip(F + n, 0, full_scale) / full_scale · (2^bits − 1))`` with
    ``n ~ N(0, noise_std_n²)`` (no draw at all when ``noise_std_n`` is 0), published as
    ``counts · full_scale / (2^bits − 1)`` newtons: the ADC's resolution is ``full_scale / (2^bits − 1)``.
    Both nodes sample at the same instants ``offset_us + k · period``.
    """

    sample_rate_hz: int = param(500, "sampling rate of each force sensor", unit="Hz", low=1, high=20000)
    offset_us: int = param(0, "phase of the sampling instants within a period", unit="µs", low=0, high=1_000_000)
    adc_bits: int = param(12, "ADC resolution", unit="bit", low=4, high=24)
    full_scale_n: float = param(300.0, "ADC full scale (the largest force it can read)", unit="N", low=1.0, high=10000.0)
    noise_std_n: float = param(0.2, "standard deviation of the Gaussian sensor noise; 0 turns noise off", unit="N", low=0.0, high=50.0)
    heartbeat_period_us: int = param(100_000, "period of each sensor node's heartbeat frame", unit="µs", low=1000, high=10_000_000)

    @property
    def period_us(self) -> int:
        """Sampling period, rounded to whole microseconds."""
        return max(1, round(1_000_000 / self.sample_rate_hz))

    @property
    def resolution_n(self) -> float:
        """Force per ADC count."""
        return self.full_scale_n / (2**self.adc_bits - 1)


@dataclass(frozen=True)
class StepperNodeConfig:
    """The stepper driver node: pulse limits, status reporting and stall detection."""

    min_interval_us: int = param(500, "shortest time between two step pulses the driver accepts", unit="µs", low=1, high=1_000_000)
    status_period_us: int = param(20_000, "period of the status frame while idle (it is also sent after every move)", unit="µs", low=1000, high=10_000_000)
    heartbeat_period_us: int = param(100_000, "period of the driver's heartbeat frame", unit="µs", low=1000, high=10_000_000)


@dataclass(frozen=True)
class CpuCosts:
    """Modelled execution times of the firmware's work on the ARM core (Cortex-M class), µs per activation."""

    rx_frame_us: int = param(12, "CAN reception: one frame read from the FIFO and decoded", unit="µs", low=0, high=100_000)
    observation_us: int = param(25, "control: building the observation from the latest readings", unit="µs", low=0, high=100_000)
    coproc_io_us: int = param(10, "control: writing the observation / reading the action over the coprocessor's bus", unit="µs", low=0, high=100_000)
    mapping_us: int = param(15, "control: the command mapping (action → stepper command)", unit="µs", low=0, high=100_000)
    tx_frame_us: int = param(8, "encoding one frame and writing it to a transmit mailbox", unit="µs", low=0, high=100_000)
    safety_check_us: int = param(20, "safety supervisor: one pass over every rule", unit="µs", low=0, high=100_000)
    exercise_tick_us: int = param(15, "exercise state machine: one tick", unit="µs", low=0, high=100_000)
    telemetry_record_us: int = param(6, "telemetry: one RL-step record written to flash", unit="µs", low=0, high=100_000)
    telemetry_flush_us: int = param(40, "telemetry: one flush of the RAM buffer to flash", unit="µs", low=0, high=100_000)


@dataclass(frozen=True)
class FirmwareConfig:
    """Periods, deadlines and priorities of the ARM firmware's tasks (larger priority is more urgent)."""

    safety_period_us: int = param(1000, "safety supervisor period (a protective stop follows a trigger within it)", unit="µs", low=100, high=100_000)
    exercise_period_us: int = param(10_000, "exercise state machine period (it also sends the controller state frame)", unit="µs", low=1000, high=1_000_000)
    telemetry_period_us: int = param(100_000, "telemetry flush period", unit="µs", low=1000, high=10_000_000)
    watchdog_periods: int = param(10, "the independent watchdog's window, in exercise periods (the exercise task kicks it)", low=2, high=10_000)
    heartbeat_timeout_us: int = param(350_000, "a node whose heartbeat is older than this is lost", unit="µs", low=1000, high=60_000_000)
    sensor_deadline_us: int = param(5000, "a fresh force sample must arrive within this after the stepper moved (2.5 sample periods: one lost sample is tolerated)", unit="µs", low=100, high=1_000_000)
    coproc_deadline_us: int = param(5000, "an inference must finish within this after its start (paper-size actors take ≈ 2.6 ms on an episode's first, T-step, inference)", unit="µs", low=10, high=1_000_000)
    control_deadline_us: int = param(3000, "RL step budget: from its inputs ready (KENV: fresh samples; DENV: release) to the stepper command sent", unit="µs", low=100, high=1_000_000)
    sample_settle_us: int = param(600, "a force frame reaches the controller within this of its sample (KENV waits for samples received this long after the step)", unit="µs", low=0, high=100_000)
    stepper_timeout_us: int = param(20_000, "the driver must report a move done within its duration plus this", unit="µs", low=1000, high=10_000_000)
    move_guard_us: int = param(3000, "DENV: a move's pulses end this long before the next RL step (whose observation must see the arm there)", unit="µs", low=0, high=1_000_000)
    trajectory_chunk_us: int = param(50_000, "homing, extension: the longest stretch of a trajectory sent as one command", unit="µs", low=1000, high=10_000_000)
    wall_clock_allowance_us: int = param(20_000, "added to the sensor, coprocessor and stepper deadlines on a wall clock, where the host's own lateness (reported) would trip them", unit="µs", low=0, high=10_000_000)
    rx_queue: int = param(64, "CAN receive FIFO depth (frames); an overflow is counted", low=1, high=4096)
    telemetry_ram_records: int = param(4096, "RL-step records held in RAM before the oldest are dropped", low=16, high=10_000_000)
    costs: CpuCosts = param(CpuCosts(), "modelled CPU costs")


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety supervisor (independent of the learned policy)."""

    force_limit_n: float = param(200.0, "either cuff force above this stops the motion", unit="N", low=1.0, high=10000.0)
    speed_limit: float = param(1.2, "DENV actor: no move faster than this multiple of the prescribed minimum-jerk peak speed (envs/pace.py's limit); a faster command is slowed to it and counted (0: off)", low=0.0, high=100.0)
    force_min_n: float = param(0.0, "the smallest cuff force a sensor can report (the load cells measure compression only; the ADC clips at 0 N): a lower sample is a faulty or spoofed sensor", unit="N", low=-10000.0, high=0.0)
    stop_frame_deadline_us: int = param(2000, "the ProtectiveStop frame must be on the bus within this of the trip (one supervisor period plus two frame times, with margin), else stop_not_sent is recorded", unit="µs", low=100, high=1_000_000)
    motion_settle_us: int = param(50_000, "a driver that never reports a standstill: position changes in statuses received later than this after the trip are motion while stopped", unit="µs", low=1000, high=10_000_000)
    flood_window_us: int = param(10_000, "the bus monitor counts frames in windows of this length", unit="µs", low=1000, high=1_000_000)
    flood_frames_per_id: int = param(20, "more frames of one DBC identifier than this in a window is a babbling node (fast cyclic frames get twice their rate)", low=2, high=100_000)
    flood_unknown_frames: int = param(4, "more frames with identifiers the DBC does not define than this in a window is a flood", low=0, high=100_000)
    bus_error_frames: int = param(8, "more error frames than this in a flood window is a disturbed bus (bus_error)", low=0, high=100_000)
    flood_load_limit: float = param(0.9, "a bus busier than this share of a window is flooded", low=0.1, high=1.0)


@dataclass(frozen=True)
class ExerciseConfig:
    """One shoulder exercise: flexion by the actor, extension and homing by the firmware.

    A repetition is flexion from rest (step 0) to the target (the env's range: 750 steps = 90° by default),
    then extension back to rest along a minimum-jerk profile of ``lower_s``, then ``rest_s`` at rest.
    A flexion that has not reached the target ``repetition_timeout_s`` after it began ends safely: the
    stepper holds for ``hold_s``, then lowers the arm under control (cause recorded).
    """

    name: str = param("shoulder-flexion", "name of the exercise")
    repetitions: int = param(5, "repetitions in a session", low=1, high=10000)
    rest_s: float = param(2.0, "pause at rest between repetitions", unit="s", low=0.0, high=3600.0)
    lower_s: float = param(5.0, "duration of the controlled extension back to rest", unit="s", low=0.2, high=600.0)
    hold_s: float = param(1.0, "hold before lowering after a repetition timed out", unit="s", low=0.0, high=600.0)
    repetition_timeout_s: float = param(20.0, "a flexion not at the target after this ends safely", unit="s", low=0.1, high=3600.0)
    homing_interval_us: int = param(20_000, "pulse interval when homing to rest", unit="µs", low=500, high=1_000_000)


@dataclass(frozen=True)
class WheelchairConfig:
    """The whole emulated wheelchair: nodes, firmware, safety, exercise, and the simulated patient.

    The arm, stepper and gearbox constants are the env's (the actor's env config, :func:`firmware_sim.plant.env_config`):
    the plant models them and the firmware's mappings use them, so both agree with what the actor was trained on.
    """

    sensors: SensorConfig = param(SensorConfig(), "force sensor nodes")
    stepper: StepperNodeConfig = param(StepperNodeConfig(), "stepper driver node")
    firmware: FirmwareConfig = param(FirmwareConfig(), "ARM firmware tasks")
    safety: SafetyConfig = param(SafetyConfig(), "safety supervisor limits")
    exercise: ExerciseConfig = param(ExerciseConfig(), "the exercise")
    patient: str = param("constant", "patient profile: a shipped name (envs/patients) or a YAML path")


def shipped_exercises() -> list[str]:
    """Names of the exercises shipped in ``firmware_sim/configs``."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def load_exercise(source: str | Path | None) -> ExerciseConfig:
    """An exercise by shipped name, YAML path, or ``None`` (the default ``shoulder-flexion``)."""
    if source is None:
        return ExerciseConfig()
    path = Path(source)
    if not path.suffix:
        path = CONFIG_DIR / f"{source}.yaml"
        if not path.is_file():
            raise ConfigError(
                f"unknown exercise {str(source)!r}; shipped exercises: {', '.join(shipped_exercises())} "
                "(or give the path of a YAML file)"
            )
    return load_config(ExerciseConfig, path)

