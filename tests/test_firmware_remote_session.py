"""A whole exercise with the wheelchair's real stepper driver in a second process, over python-can-remote.

The bus is served with ``can_remote.RemoteServer`` on 127.0.0.1 (a free port, the fixture of
:mod:`tests.test_firmware_remote`). ``python -m firmware_sim.nodes.stepper_process`` runs the driver
(:class:`firmware_sim.nodes.stepper.StepperNode` on its own wall-clock kernel and remote :class:`CanBus`) in its
own process; the rest of the wheelchair — firmware tasks, force sensors, coprocessor, plant — runs here on the
same remote bus (wall clock), the plant following the driver's StepperStatus reports
(:class:`firmware_sim.nodes.remote_stepper.RemoteStepper`). The ``shoulder-flexion-quick`` session must complete
with every step the driver made followed by the plant. Every wait is bounded; nothing is timed.

Under host load the test keeps its meaning by judging what lateness cannot change: that every step the driver
made was followed by the plant and no frame was lost. Two wall-clock processes cannot run in lockstep with a
virtual clock, and their lateness is physics here (a late command restarts the pulse train from standstill, a
jerk on the arm), so a protective stop is accepted when the host was measurably late and its cause is one
lateness can give; an unloaded run must complete with no stop.
"""

from __future__ import annotations

import json
import signal
from dataclasses import replace

from firmware_sim.bus import BusConfig
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import Phase
from firmware_sim.nodes.remote_stepper import RemoteStepper
from firmware_sim.summary import summarise
from firmware_sim.tasks.exercise import Outcome
from firmware_sim.wheelchair import Wheelchair
from rtos import WallClock
from tests.test_firmware_remote import _end, _spawn, _wait_line, server  # noqa: F401  (server is a fixture)

#: Wall-clock bound of the session (about 19 s of kernel time: flexion ≈ 8 s, the extension, the rest).
SESSION_S = 90.0
#: The flexion's own timeout (the quick exercise's is 12 s). Each of its 750 RL steps waits for the driver's
#: status across two websocket hops, so a few ms of round trip per step stretch an 8 s flexion past 12 s. An
#: idle CI run ended complete, with no protective stop and 0 repetitions done: the flexion had timed out.
#: The test is about the remote driver being followed, not about its speed.
FLEXION_TIMEOUT_S = 40.0
#: Stops that host lateness alone can cause on this rig: a jerk from a late command, a late sample or status.
LATENESS_CAUSES = {"force_limit", "sensor_deadline", "stepper_stall", "coproc_deadline", "heartbeat_lost"}
#: Duration of the extension (s); see :func:`_config`.
LOWER_S = 10.0


def _config() -> WheelchairConfig:
    """The quick exercise, made to tolerate a loaded host.

    The status frames cross two websocket hops and two processes' schedulers, so the wall-clock allowance, the
    heartbeat timeout, the watchdog's window (2 s) and the flexion's timeout (``FLEXION_TIMEOUT_S``) are generous. The extension is slowed to ``LOWER_S``:
    the trajectory job sends each
    chunk when the driver reports the previous one done, and a round trip longer than the pulse interval makes
    the driver restart the train from standstill (its reference rule). At the quick exercise's 2 s extension
    the fastest interval is ≈ 1.4 ms, and a stop-and-go there jerks the arm past the 200 N force limit
    (a restart at d ≤ 4 ms does); at ``LOWER_S`` the fastest interval is ≈ 7 ms, where a restart is a few N.
    """
    cfg = WheelchairConfig(exercise=replace(load_exercise("shoulder-flexion-quick"), lower_s=LOWER_S,
                                            repetition_timeout_s=FLEXION_TIMEOUT_S))
    fw = replace(cfg.firmware, wall_clock_allowance_us=500_000, heartbeat_timeout_us=2_000_000, watchdog_periods=200)
    return replace(cfg, firmware=fw)


def test_a_session_completes_with_the_real_stepper_driver_in_a_second_process(server):  # noqa: F811
    node = _spawn(["-m", "firmware_sim.nodes.stepper_process", "--channel", server, "--seconds", "120"])
    try:
        assert _wait_line(node, "ready", 30), "the stepper process did not connect to the server"
        bus = BusConfig(interface="remote", channel=server, poll_us=500)
        with Wheelchair(_config(), clock=WallClock(), bus=bus, seed=1, remote_stepper=True) as w:
            w.run_session(seconds=SESSION_S)
            assert isinstance(w.stepper, RemoteStepper)
            ex = w.firmware.exercise
            summary = summarise(w)
            followed, position, malformed = w.stepper.followed, w.plant.position, w.bus.counters.malformed
            assert w.session_over(), f"the session did not end within {SESSION_S} s (phase {ex.phase.name})"
        out, err = _end(node, signal.SIGTERM)
    finally:
        _end(node, signal.SIGTERM)
    assert node.returncode == 0, err
    driver = json.loads(out.strip().splitlines()[-1])
    ses = summary["session"]
    # What holds whatever the host's load: the driver in the other process made every step it was commanded, the
    # plant here followed each one and ended where its rotor is, and no frame was lost or garbled on the way.
    assert driver["fault"] == "none" and driver["lost"] == 0
    assert followed == driver["moved"] and position == driver["position"]
    assert malformed == 0 and driver["malformed"] == 0 and driver["wire_errors"] == 0
    stops = summary["protective_stops"]
    lateness = (summary["time"]["lateness"] or {}).get("max_us", 0)
    if stops:
        # Under host load the two processes' lateness is physics here: a command that reaches the driver later
        # than its pulse interval restarts the train from standstill, and that jerk can push the cuff past the
        # force limit (seen at load ≈ 3: 202.78 N). Such a stop is the safety chain working, not the following
        # failing; it is accepted only when the host was measurably late, only with a cause lateness can give,
        # and the following invariants above hold through it.
        assert lateness > 1000, (stops, lateness)
        assert {s["cause"] for s in stops} <= LATENESS_CAUSES, stops
        return
    assert driver["refused"] == 0
    assert ses["complete"] and ses["phase"] == Phase.IDLE.name.lower() and ses["repetitions_done"] == 1
    (rep,) = ses["repetitions"]
    assert rep["outcome"] == Outcome.TARGET_REACHED.value and rep["rl_steps"] == 750
    assert driver["moved"] >= 2 * 750  # 750 flexion steps up, the extension back down
