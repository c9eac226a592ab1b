"""Benchmark of the emulated wheelchair: real-time factor, cost beside a bare closed-loop run, profile, lateness.

1. **Virtual-time session.** A KENV session of ``--repetitions`` repetitions (default 5; the shipped
   ``shoulder-flexion`` exercise: flexion by the actor, 5 s controlled extension, 2 s rest) in virtual
   time, for each actor: the paper-size network (512-512-384, SLeaky, T = 16, τ = 6, int8; untrained,
   ``SpikingActorSpec.random`` with KENV's normalisation, signed with a throwaway key — no trained paper-size
   run is shipped) and the shipped trained actor (``firmware_sim/images``, 128-128). Figures: kernel time,
   wall time and process CPU time, real-time factor (kernel s per wall s and per CPU s), CPU µs per RL step
   during flexion (the exercise's transitions bracket it). Goal: RTF ≥ 5×.
2. **Bare closed-loop run of the same image**, in the same process right after: the same number of episodes
   of KENV (``envs.episode.run_episode``, seeds 0..N-1), the actor on the coprocessor's command interface in
   virtual time, as ``neurehab coproc run`` does — the same RL steps without kernel, bus, nodes or firmware.
   Ratio: wheelchair flexion CPU / bare CPU (goal ≤ 2×) and whole session / bare.
3. **Profile** (cProfile, one repetition of the shipped actor): own time (``tottime``) grouped by where the
   code lives — coprocessor (``neuromorphic_coproc``), CAN (``firmware_sim`` bus / frames / timing / log,
   cantools, python-can), kernel (``rtos``), plant (``firmware_sim/plant.py`` and ``envs``), nodes, firmware
   tasks, other. Profiling inflates small calls most, so the shares are indicative.
4. **Fidelity** (``--fidelity-seeds``): per seed, the shipped actor's return in KENV (its own sensor noise
   0.2 N) and on the wheelchair (one repetition; sensor noise 0.2 N, 12-bit ADC, 0.01 N frames, µs delays),
   then both with noise off, and the env once more with the wheelchair's quantisation of forces and delays —
   which must equal the quiet wheelchair exactly.
5. **Wall-clock mode**: ``--wall-seconds`` of the shipped actor's session paced by ``rtos.WallClock``: the
   clock's lateness (each wait's wake-up minus its due time) and the control loop's response and late releases.
6. **One force frame's cost** (``--frame-costs N`` frames, 0: skip): the per-event path the session repeats
   ≈ 1 300 times a virtual second, measured alone in CPU µs per frame (best of 3): the whole path (an ADC timer
   sends a ``ForceTop``/``ForceBottom`` frame, it arbitrates, completes, is seen by the bus monitor and
   delivered into the controller's RX queue, whose task charges 12 µs and takes it; every frame a new payload, in
   the repeats too, as the sensors' sample counters give), the same events through the
   kernel alone (three timer events and one task wake-up per frame, no bus), and the pieces: encoding in process
   (the DBC layouts) and by cantools (what a log writer or a ``remote`` / ``socketcan`` wire costs), the exact
   stuff-bit count, decoding, the bus monitor. What remains after them is the bus's own book-keeping (queueing,
   arbitration, end of frame, routing, counters) and the ADC callback building the signals.

CPU time (``time.process_time``) is reported beside wall time: on a shared machine wall time also measures the
neighbours. Pause background training for the measurement (``pkill -STOP -f 'neurehab.cli train'`` … ``-CONT``).

Usage: ``python benchmarks/wheelchair.py [--repetitions N] [--wall-seconds S] [--skip-paper] [--skip-profile]
[--frame-costs N] [--results benchmarks/results/wheelchair-KIND.json]``. ``KIND`` is the CPU's kind
(``benchmarks.record.cpu_kind``: vendor, family and widest vector extension, e.g. ``amd-epyc-avx512bf16``),
recorded in the figures with the extensions (avx2, avx512f, avx512_bf16, amx); RESULTS.md keeps one table per
kind. ``--isa avx2`` (:mod:`benchmarks.isa`) re-executes the script with numpy, OpenBLAS, torch and the C kernels
capped at AVX2 — an AVX2-only CPU emulated on this one, recorded as the kind ``…-avx2-emulated`` (its own file
and table; the microarchitecture is still this chip's) — and writes nothing where the cap did not take effect.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import json
import pstats
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import isa  # noqa: E402
from benchmarks.record import add_results_argument, pin_blas_threads, write_result  # noqa: E402

THREADS = pin_blas_threads()  # before numpy loads: the wheelchair and the bare run with the same BLAS threads
ISA = isa.apply()  # --isa avx2: re-executes with the caps set, before numpy and torch load

import numpy as np  # noqa: E402
from envs.episode import run_episode  # noqa: E402
from envs.kinematic import KinematicEnv  # noqa: E402
from envs.observation import KINEMATIC_OBS_HIGH, KINEMATIC_OBS_LOW, kinematic_observation  # noqa: E402
from firmware_sim.config import WheelchairConfig, load_exercise  # noqa: E402
from firmware_sim.frames import Phase  # noqa: E402
from firmware_sim.summary import summarise  # noqa: E402
from firmware_sim.tasks.exercise import Transition  # noqa: E402
from firmware_sim.wheelchair import DEFAULT_IMAGE, SHIPPED_KEY, Wheelchair  # noqa: E402
from neuromorphic_coproc import (  # noqa: E402
    Coprocessor,
    NeuronKind,
    Quantisation,
    SigningKey,
    SpikingActorSpec,
    build_image,
    load_profile,
    load_public_key,
)
from rtos import WallClock  # noqa: E402

PAPER = (512, 512, 384)


def paper_image(key: SigningKey) -> bytes:
    """An untrained paper-size KENV actor (SLeaky, T = 16, τ = 6) as a signed int8 image."""
    low, high = KINEMATIC_OBS_LOW.astype(np.float64), KINEMATIC_OBS_HIGH.astype(np.float64)
    env = KinematicEnv()
    a_low, a_high = float(env.action_space.low[0]), float(env.action_space.high[0])
    spec = SpikingActorSpec.random(5, 1, PAPER, seed=0, neuron=NeuronKind.SLEAKY, T=16, tau=6,
                                   action_scale=(a_high - a_low) / 2, action_bias=(a_high + a_low) / 2)
    spec = spec.replace(obs_offset=((high + low) / 2).astype(np.float32), obs_scale=(2 / (high - low)).astype(np.float32),
                        metadata={"env": "NeuRehab/Kinematic-v0", "run": "untrained-paper-size"})
    calib = np.random.default_rng(0).uniform(low, high, size=(512, 5)).astype(np.float32)
    return build_image(spec, Quantisation.INT8, key, calibration=calib)


def session_config(repetitions: int) -> WheelchairConfig:
    # An untrained actor may step slowly: a generous timeout keeps every repetition a full flexion.
    ex = replace(load_exercise("shoulder-flexion"), repetitions=repetitions, repetition_timeout_s=60.0)
    return WheelchairConfig(exercise=ex)


def virtual_session(image: bytes, keys: list[bytes], repetitions: int) -> dict[str, Any]:
    """Run one session; CPU time is split into flexion and the rest by the exercise's transitions."""
    w = Wheelchair(session_config(repetitions), image=image, trusted_keys=keys, seed=0)
    flexion_cpu = [0.0]
    mark = [0.0]
    # the kernel's events during flexion (timer callbacks, task dispatches) and the bus's frames, for the floor
    events = {"timer_events": 0, "dispatches": 0, "frames": 0}
    at_start = dict(events)

    def counts() -> dict[str, int]:
        k = w.kernel.stats()
        return {"timer_events": k.timer_events, "dispatches": k.switches, "frames": w.bus.counters.frames}

    def on_transition(tr: Transition) -> None:
        now = time.process_time()
        if tr.new is Phase.FLEXION:
            at_start.update(counts())
            mark[0] = time.process_time()  # the counting itself is not flexion's
        elif tr.old is Phase.FLEXION:
            flexion_cpu[0] += now - mark[0]
            for key, value in counts().items():
                events[key] += value - at_start[key]

    w.firmware.exercise.listeners.append(on_transition)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    w.run_session()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    s = summarise(w)
    w.close()
    steps = s["control"]["rl_steps"]
    kernel_s = s["time"]["kernel_s"]
    per_step = {f"{key}_per_rl_step": value / steps if steps else None for key, value in events.items()}
    return {**per_step,
        "kernel_s": kernel_s, "wall_s": wall, "cpu_s": cpu, "rtf_wall": kernel_s / wall, "rtf_cpu": kernel_s / cpu,
        "rl_steps": steps, "flexion_cpu_s": flexion_cpu[0],
        "flexion_cpu_us_per_rl_step": 1e6 * flexion_cpu[0] / steps if steps else None,
        "repetitions_done": s["session"]["repetitions_done"], "returns": s["session"]["returns"],
        "protective_stops": len(s["protective_stops"]), "bus_load": s["bus"]["load"], "bus_frames": s["bus"]["frames"],
        "spikes_per_rl_step": s["coprocessor"]["spikes_per_rl_step"]["mean"],
        "latency_us": s["coprocessor"]["latency_us"]["mean"],
        "energy_uj_per_inference": s["coprocessor"]["energy_uj_per_inference"]["mean"],
        "control_response_max_us": s["control"]["response"]["max_us"], "deadline_misses": s["control"]["deadline_misses"],
    }


def bare_run(image: bytes, keys: list[bytes], episodes: int) -> dict[str, Any]:
    """The same image closed-loop on KENV through the coprocessor's command interface, nothing else."""
    device = Coprocessor(keys, load_profile("loihi"))
    device.load_image(image, 0)
    env = KinematicEnv()
    clock = [0]

    def act(obs: np.ndarray) -> np.ndarray:
        device.write_observation(obs, clock[0])
        clock[0] = device.start(clock[0])
        return device.read_action(clock[0])

    cpu0, wall0 = time.process_time(), time.perf_counter()
    steps, returns = 0, []
    for ep in range(episodes):
        device.reset_state(clock[0])
        result = run_episode(env, act, seed=ep)
        steps += result.length
        returns.append(result.episode_return)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {"episodes": episodes, "rl_steps": steps, "wall_s": wall, "cpu_s": cpu, "cpu_us_per_rl_step": 1e6 * cpu / steps,
            "returns": returns}


def event_floor(n: int) -> dict[str, float]:
    """The least a discrete-event kernel in CPython can pay per event, CPU µs (best of 3 runs of ``n``).

    ``timer_event_us``: a heap entry pushed and popped and an empty callback called, what every timer callback,
    arbitration and end of frame needs at least; ``dispatch_us``: a ready task taken off a deque and one
    ``send`` into a generator that does nothing but yield, what every task dispatch needs at least. Neither does
    any of the firmware's work (no state, no statistics, no checks), so the session's event counts times these
    are a lower bound on its kernel's cost whatever the kernel's code.
    """
    import heapq
    from collections import deque

    def nothing() -> None:
        return None

    def timer_events() -> None:
        heap: list[tuple[int, int, Any]] = []
        push, pop = heapq.heappush, heapq.heappop
        for i in range(n):
            push(heap, (i, i, nothing))
            pop(heap)[2]()

    def idle() -> Any:
        while True:
            yield None

    def dispatches() -> None:
        gen = idle()
        next(gen)
        ready: deque[Any] = deque()
        for _ in range(n):
            ready.append(gen)
            ready.popleft().send(None)

    return {"timer_event_us": _best_us(timer_events, 1) / n, "dispatch_us": _best_us(dispatches, 1) / n}


CATEGORIES = (
    ("coprocessor", ("neuromorphic_coproc",)),
    ("CAN (encode/decode, timing, bus, log)", ("firmware_sim/bus", "firmware_sim/frames", "firmware_sim/canlog",
                                               "cantools", "/can/")),
    ("kernel", ("/rtos/",)),
    ("plant (env physics)", ("firmware_sim/plant", "/envs/", "gymnasium")),
    ("nodes", ("firmware_sim/nodes",)),
    ("firmware tasks", ("firmware_sim/tasks", "firmware_sim/firmware")),
)


def profile(image: bytes, keys: list[bytes]) -> dict[str, Any]:
    cfg = session_config(1)
    w = Wheelchair(cfg, image=image, trusted_keys=keys, seed=0)
    prof = cProfile.Profile()
    prof.enable()
    w.run_session()
    prof.disable()
    w.close()
    stats = pstats.Stats(prof)
    shares: dict[str, float] = {name: 0.0 for name, _ in CATEGORIES}
    shares["numpy and other"] = 0.0
    for (filename, _, _), (_, _, tottime, _, _) in stats.stats.items():  # type: ignore[attr-defined]
        for name, needles in CATEGORIES:
            if any(n in filename for n in needles):
                shares[name] += tottime
                break
        else:
            shares["numpy and other"] += tottime
    total = sum(shares.values())
    return {"total_profiled_s": total, "share": {k: v / total for k, v in shares.items()}}


def wall_session(seconds: float) -> dict[str, Any]:
    # The earlier sections leave a heap whose next full collection took 25-38 ms on this machine: falling inside
    # the paced session it was 25-38 ms of lateness and a sensor_deadline stop. The session starts collected, so
    # it measures its own pauses, not the earlier sections' garbage.
    gc.collect()
    w = Wheelchair(session_config(1), clock=WallClock(), seed=0)
    w.run_session(seconds)
    s = summarise(w)
    w.close()
    lat = s["time"]["lateness"]
    return {"seconds": seconds, "lateness": lat, "control_response": s["control"]["response"],
            "late_releases": s["control"]["late_releases"], "deadline_misses": s["control"]["deadline_misses"],
            "rl_steps": s["control"]["rl_steps"], "sensor_wait": s["control"]["sensor_wait"],
            "late_steps": s["plant"]["late_pulses"], "kernel_s": s["time"]["kernel_s"],
            "protective_stops": s["protective_stops"]}


def _env_return(image: bytes, keys: list[bytes], seed: int, noise_n: float, adc: Any = None) -> float:
    """One KENV episode of ``image``; ``adc`` (a force sensor node) quantises the forces the actor sees, and the
    delays are rounded to the µs a StepperCommand carries, as on the wheelchair."""
    device = Coprocessor(keys, load_profile("loihi"))
    device.load_image(image, 0)
    env = KinematicEnv(replace(KinematicEnv().cfg, force_noise_n=noise_n))
    clock = [0]
    kw = dict(arm=env.cfg.arm, stepper=env.cfg.stepper, delay_min_ms=env.cfg.delay_min_ms, delay_max_ms=env.cfg.delay_max_ms)
    last = [env.cfg.delay_max_ms]

    def act(obs: np.ndarray) -> np.ndarray:
        if adc is not None:
            obs = kinematic_observation(round(adc.convert(env.force_top), 2), round(adc.convert(env.force_bottom), 2),
                                        env.step_count, last[0], **kw)
        device.write_observation(obs, clock[0])
        clock[0] = device.start(clock[0])
        a = device.read_action(clock[0])
        if adc is None:
            return a
        last[0] = round(min(max(float(a[0]), env.cfg.delay_min_ms), env.cfg.delay_max_ms) * 1000) / 1000.0
        return np.array([last[0]])

    device.reset_state(0)
    return run_episode(env, act, seed=seed).episode_return


def fidelity(seeds: int) -> dict[str, Any]:
    """Per seed: the shipped actor's return in KENV and on the wheelchair (one repetition), with and without noise."""
    image, keys = DEFAULT_IMAGE.read_bytes(), [load_public_key(SHIPPED_KEY)]
    rows = []
    for seed in range(seeds):
        row: dict[str, Any] = {"seed": seed}
        for noise, label in ((0.2, "noise"), (0.0, "quiet")):
            ex = replace(load_exercise("shoulder-flexion-quick"), repetitions=1, repetition_timeout_s=60.0)
            cfg = WheelchairConfig(exercise=ex, sensors=replace(WheelchairConfig().sensors, noise_std_n=noise))
            w = Wheelchair(cfg, seed=seed)
            w.run_session()
            (rep,) = w.firmware.exercise.s.repetitions
            row[f"wheelchair_{label}"] = rep.env_return
            row[f"env_{label}"] = _env_return(image, keys, seed, noise)
            if noise == 0.0:
                row["env_quiet_quantised"] = _env_return(image, keys, seed, 0.0, adc=w.sensors[0])
            w.close()
        rows.append(row)
    def stat(key: str) -> dict[str, float]:
        xs = np.array([r[key] for r in rows], float)
        return {"mean": float(xs.mean()), "std": float(xs.std())}
    keys_ = ("env_noise", "wheelchair_noise", "env_quiet", "wheelchair_quiet", "env_quiet_quantised")
    return {"seeds": seeds, "rows": rows, "summary": {k: stat(k) for k in keys_},
            "quiet_exact": all(r["wheelchair_quiet"] == r["env_quiet_quantised"] for r in rows)}


def _best_us(fn: Any, n: int) -> float:
    """CPU µs per call of ``fn`` (called ``n`` times), best of 3."""
    best = float("inf")
    for _ in range(3):
        t0 = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, time.process_time() - t0)
    return 1e6 * best / n


def _frame_path_us(frames: int, with_bus: bool) -> float:
    """CPU µs per force frame through a bus with the controller's RX task (``with_bus``), or the same kernel
    events without a bus: an ADC timer, two further timer events (arbitration, end of frame), a queue hand-over."""
    from firmware_sim.bus import CanBus
    from firmware_sim.bus_monitor import BusMonitor
    from firmware_sim.frames import Frame, Node
    from rtos import Charge, Kernel, VirtualClock

    best = float("inf")
    count = [0]  # continued across the repeats: their payloads are new too, as a session's are
    for _ in range(3):
        k = Kernel(VirtualClock())
        got = [0]
        if with_bus:
            bus = CanBus(k)
            rx = bus.attach(Node.ARM_CTRL).rx
            BusMonitor(bus, Node.ARM_CTRL)

            def sample(port: Any, frame: Frame) -> None:
                count[0] += 1
                force = round(12.34 + (count[0] % 97) * 0.37, 2)
                port.send(frame, {"Force": force, "SampleCounter": count[0] & 0xFFFF})

            for node, frame in ((Node.FORCE_TOP, Frame.FORCE_TOP), (Node.FORCE_BOTTOM, Frame.FORCE_BOTTOM)):
                k.call_every(2000, sample, bus.attach(node, queue=False), frame, name=f"adc-{node.value}")
        else:
            bus = None
            rx = k.queue(16)

            def stage(i: int) -> None:
                if i:
                    k.post(k.now + 100, stage, i - 1, name="stage")
                else:
                    rx.put_nowait(1)

            k.call_every(1000, stage, 2, name="adc")

        def task() -> Any:
            get, charge = rx.get(), Charge(12)
            while True:
                yield get
                yield charge
                got[0] += 1

        k.spawn("can_rx", 5, task)
        t0 = time.process_time()
        k.run(until_us=frames * 1000)
        best = min(best, (time.process_time() - t0) / max(got[0], 1))
        if bus is not None:
            bus.shutdown()
    return 1e6 * best


def frame_costs(frames: int) -> dict[str, float]:
    """One force frame's path and its pieces, CPU µs per frame (module docstring, 6)."""
    from firmware_sim.bus import CanBus, message_bits
    from firmware_sim.bus_monitor import BusMonitor
    from firmware_sim.frames import Frame, Node, decode, encode
    from rtos import Kernel, VirtualClock

    sig = {"Force": 12.34, "SampleCounter": 0}
    count = [0]

    def fresh() -> dict[str, Any]:  # a new payload each time, as the sensors' counters give
        count[0] += 1
        sig["SampleCounter"] = count[0] & 0xFFFF
        return sig

    # the paths first, each on its own bus: a second bus open on the virtual channel would receive (deep-copy)
    # every frame the measured one sends
    path_us, kernel_us = _frame_path_us(frames, True), _frame_path_us(frames, False)
    msg = encode(Frame.FORCE_TOP, sig, local=True)
    k = Kernel(VirtualClock())
    bus = CanBus(k)
    monitor = BusMonitor(bus, Node.ARM_CTRL)

    def monitored() -> None:
        k._now += 500  # the frames of a session are spread over time (each 10 ms window holds ~20)
        monitor._on_frame(msg, Node.FORCE_TOP, 150)

    out = {
        "frame_path_us": path_us,
        "kernel_events_us": kernel_us,
        "encode_in_process_us": _best_us(lambda: encode(Frame.FORCE_TOP, fresh(), local=True), frames),
        "encode_cantools_us": _best_us(lambda: encode(Frame.FORCE_TOP, fresh()), frames),
        "stuff_bits_us": _best_us(lambda: message_bits(encode(Frame.FORCE_TOP, fresh(), local=True)), frames),
        "decode_us": _best_us(lambda: decode(msg), frames),
        "monitor_us": _best_us(monitored, frames),
    }
    out["stuff_bits_us"] -= out["encode_in_process_us"]  # measured on fresh payloads, so with their encoding
    bus.shutdown()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repetitions", type=int, default=5)
    ap.add_argument("--wall-seconds", type=float, default=8.0)
    ap.add_argument("--skip-paper", action="store_true", help="only the shipped actor")
    ap.add_argument("--skip-profile", action="store_true")
    ap.add_argument("--threads", type=int, default=1, help="BLAS / OpenMP threads (read before numpy loads; default 1)")
    ap.add_argument("--fidelity-seeds", type=int, default=5, help="seeds of the env / wheelchair return comparison (0: skip)")
    ap.add_argument("--floor-events", type=int, default=200000, help="events of the kernel floor measurement")
    ap.add_argument("--frame-costs", type=int, default=20000, help="frames of the per-frame cost measurement (0: skip)")
    isa.add_argument(ap)
    cpu = isa.recorded_cpu()  # the emulated kind under --isa avx2
    add_results_argument(ap, f"wheelchair-{cpu['kind']}.json")  # one file, and one RESULTS.md table, per CPU kind
    ns = ap.parse_args(argv)
    if ns.isa != ISA.value:  # main(argv) called with an --isa the process did not start with: not applied
        ap.error(f"--isa {ns.isa}: give it on the command line (it is applied before numpy loads); this process runs "
                 f"{ISA.value}")
    shipped_key = load_public_key(SHIPPED_KEY)
    actors: list[tuple[str, bytes, list[bytes]]] = []
    if not ns.skip_paper:
        key = SigningKey.generate()
        actors.append(("untrained 512-512-384 sleaky τ=6", paper_image(key), [key.public_key]))
    actors.append(("shipped kenv-hsac-s1 128-128 sleaky τ=6", DEFAULT_IMAGE.read_bytes(), [shipped_key]))
    figures: dict[str, Any] = {"repetitions": ns.repetitions, "cpu": cpu, "blas_threads": THREADS, "actors": []}
    figures["event_floor"] = floor = event_floor(ns.floor_events)
    for name, image, keys in actors:
        session = virtual_session(image, keys, ns.repetitions)
        bare = bare_run(image, keys, ns.repetitions)
        row = {"actor": name, "session": session, "bare": bare,
               "flexion_over_bare": session["flexion_cpu_s"] / bare["cpu_s"],
               "session_over_bare": session["cpu_s"] / bare["cpu_s"]}
        # the kernel's floor: flexion's events per RL step at the least CPython can pay for each (event_floor)
        row["floor_us_per_rl_step"] = (session["timer_events_per_rl_step"] * floor["timer_event_us"]
                                       + session["dispatches_per_rl_step"] * floor["dispatch_us"])
        figures["actors"].append(row)
        print(f"{name}: {session['kernel_s']:.1f} s kernel time in {session['wall_s']:.1f} s wall / {session['cpu_s']:.1f} s "
              f"CPU (RTF {session['rtf_wall']:.1f}x wall, {session['rtf_cpu']:.1f}x CPU); {session['rl_steps']} RL steps, "
              f"flexion {session['flexion_cpu_us_per_rl_step']:.0f} µs CPU per RL step; bare run "
              f"{bare['cpu_us_per_rl_step']:.0f} µs per RL step; flexion / bare {row['flexion_over_bare']:.1f}x, "
              f"session / bare {row['session_over_bare']:.1f}x", flush=True)
        print(f"  per RL step of flexion: {session['timer_events_per_rl_step']:.1f} timer events, "
              f"{session['dispatches_per_rl_step']:.1f} dispatches, {session['frames_per_rl_step']:.1f} frames; their "
              f"floor {row['floor_us_per_rl_step']:.0f} µs (bare + floor = "
              f"{(bare['cpu_us_per_rl_step'] + row['floor_us_per_rl_step']) / bare['cpu_us_per_rl_step']:.2f}x bare)",
              flush=True)
    if not ns.skip_profile:
        figures["profile"] = profile(DEFAULT_IMAGE.read_bytes(), [shipped_key])
        print("profile (share of own time): " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in figures["profile"]["share"].items()))
    if ns.frame_costs > 0:
        figures["frame_costs"] = fc = frame_costs(ns.frame_costs)
        print("one force frame, CPU µs: " + ", ".join(f"{k.removesuffix('_us')} {v:.2f}" for k, v in fc.items()),
              flush=True)
    if ns.fidelity_seeds > 0:
        figures["fidelity"] = fid = fidelity(ns.fidelity_seeds)
        f = fid["summary"]
        print(f"fidelity over {ns.fidelity_seeds} seeds (one repetition each): env {f['env_noise']['mean']:.2f} ± "
              f"{f['env_noise']['std']:.2f}, wheelchair {f['wheelchair_noise']['mean']:.2f} ± {f['wheelchair_noise']['std']:.2f} "
              f"(sensor noise 0.2 N); noise off: env {f['env_quiet']['mean']:.2f}, wheelchair "
              f"{f['wheelchair_quiet']['mean']:.2f}, env with the ADC's and the frames' quantisation "
              f"{f['env_quiet_quantised']['mean']:.2f} (equal per seed: {fid['quiet_exact']})", flush=True)
    if ns.wall_seconds > 0:
        figures["wall"] = wall_session(ns.wall_seconds)
        lat = figures["wall"]["lateness"]
        wall = figures["wall"]
        resp = wall["control_response"] or {}
        stops = "; ".join(f"{e['cause']} at {e['time_us'] / 1e6:.3f} s" for e in wall["protective_stops"]) or "none"
        print(f"wall clock, {wall['kernel_s']:.2f} s: lateness mean {lat['mean_us']:.0f} µs, p99 {lat['p99_us']} µs, "
              f"max {lat['max_us']} µs over {lat['count']} waits; {wall['rl_steps']} RL steps, control response max "
              f"{resp.get('max_us', '-')} µs, {wall['late_steps']} late steps; protective stops: {stops}")
    figures["isa_check"] = check = isa.verify(ISA)  # what numpy, OpenBLAS, torch and the C kernels ran with
    isa.refuse(check, "benchmarks/wheelchair.py")
    write_result(ns.results, "benchmarks/wheelchair.py", figures, argv)
    if str(ns.results).lower() == "none":
        print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
