"""The plant (envs' physics moved by the stepper) and the force sensors' ADC, against hand computation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from envs.kinematic import KinematicConfig, KinematicEnv
from envs.physics import ArmConfig
from firmware_sim.bus import CanBus
from firmware_sim.config import SensorConfig
from firmware_sim.frames import Node
from firmware_sim.nodes.force import ForceSensorNode, SensorFault
from firmware_sim.plant import EnvKind, Plant
from rtos import Kernel, VirtualClock

ARM = ArmConfig()
M, G, L, R = ARM.mass_kg, ARM.gravity, ARM.length_m, ARM.cuff_lever_m


def test_kinematic_repetition_is_the_env_stepped_with_the_drivers_intervals() -> None:
    plant = Plant(EnvKind.KINEMATIC, "sinusoidal", seed=7)
    env = KinematicEnv(replace(KinematicConfig(), force_noise_n=0.0), patient="sinusoidal")
    env.reset(seed=7)
    plant.begin_repetition(0)
    assert plant.forces(0) == (env.force_top, env.force_bottom)
    intervals = [50_000, 20_000, 7_300, 5_000, 5_000, 12_345]
    t = 0
    total = 0.0
    for iv in intervals:
        t += iv
        plant.on_pulse(+1, t, iv)
        _, reward, _, _, info = env.step(np.array([iv / 1000.0]))
        total += reward
        # Held between pulses: a sample taken any time before the next pulse reads the env step's forces.
        assert plant.forces(t + 1) == (info["force_top"], info["force_bottom"])
        assert plant.forces(t + iv - 1) == (info["force_top"], info["force_bottom"])
    assert plant.position == len(intervals)
    assert plant.end_repetition() == total


def test_kinematic_free_model_at_rest_at_the_top_holds_the_arm_against_gravity() -> None:
    plant = Plant(EnvKind.KINEMATIC, "constant", seed=0)  # before any repetition: effort scale 1, E = 4 N·m
    plant.position = 750  # θ = 750 · 0.12° = π/2
    top, bottom = plant.forces(10_000_000)
    assert top == 0.0
    assert bottom == pytest.approx((M * G * L * math.sin(math.pi / 2) - 4.0) / R, rel=1e-12)


def test_kinematic_free_model_counts_inertia_between_pulses_and_none_once_still() -> None:
    plant = Plant(EnvKind.KINEMATIC, "constant", seed=0)
    step = plant.step_rad
    plant.on_pulse(+1, 10_000, 10_000)  # from standstill: ω 0 → step/10 ms
    plant.on_pulse(+1, 15_000, 5_000)  # ω step/10 ms → step/5 ms over 5 ms
    tau_i = M * L**2 / 3.0 * (step / 0.005 - step / 0.010) / 0.005
    theta = 2 * step
    tau_p = 4.0 * max(0.0, 1.0 - (step / 0.005) / 1.2)  # Hill's factor at the moving speed
    _, bottom = plant.forces(15_001)
    assert bottom == pytest.approx((M * G * L * math.sin(theta) + tau_i - tau_p) / R, rel=1e-9)
    top_still, bottom_still = plant.forces(15_000 + 2 * 5_000 + 1)  # still for more than two intervals
    assert plant.omega(25_001) == 0.0
    assert bottom_still == 0.0 and top_still == pytest.approx((4.0 - M * G * L * math.sin(theta)) / R, rel=1e-9)


def test_dynamic_plant_feels_the_arms_own_net_torque() -> None:
    plant = Plant(EnvKind.DYNAMIC, "constant", seed=0)
    assert plant.forces(0) == pytest.approx((4.0 / R, 0.0))  # θ = 0: no gravity torque, the patient pushes up
    plant.position = 375  # 45°
    tau_pg = -0.5 * M * G * L * math.sin(math.pi / 4)
    top, bottom = plant.forces(10_000_000)
    assert top == 0.0 and bottom == pytest.approx((4.0 + tau_pg) / -R, rel=1e-12)
    assert plant.target_steps() == 750


def test_env_kind_from_image_metadata() -> None:
    assert EnvKind.from_image_metadata({"env": "NeuRehab/Kinematic-v0"}) is EnvKind.KINEMATIC
    assert EnvKind.from_image_metadata({"env": "denv"}) is EnvKind.DYNAMIC
    with pytest.raises(ValueError, match="Pendulum-v1"):
        EnvKind.from_image_metadata({"env": "Pendulum-v1"})


_BUSES: list[CanBus] = []


@pytest.fixture(autouse=True)
def _close_buses():
    yield
    while _BUSES:
        _BUSES.pop().shutdown()


def _sensor(cfg: SensorConfig, plant: Plant, node: Node = Node.FORCE_TOP) -> ForceSensorNode:
    kernel = Kernel(VirtualClock())
    _BUSES.append(CanBus(kernel))
    return ForceSensorNode(kernel, _BUSES[-1], plant, node, cfg, seed=0)


def test_adc_quantises_clips_and_adds_a_bias_exactly() -> None:
    cfg = SensorConfig(noise_std_n=0.0, adc_bits=12, full_scale_n=300.0)
    s = _sensor(cfg, Plant(EnvKind.KINEMATIC))
    lsb = 300.0 / 4095
    assert cfg.resolution_n == lsb
    assert s.convert(61.064) == round(61.064 / 300.0 * 4095) * lsb
    assert s.convert(-3.0) == 0.0
    assert s.convert(1000.0) == 300.0
    s.inject(SensorFault.BIAS, bias_n=10.0)
    assert s.convert(5.0) == round(15.0 / 300.0 * 4095) * lsb


def test_sensor_noise_is_seeded_and_off_at_zero() -> None:
    plant = Plant(EnvKind.KINEMATIC)
    a = _sensor(SensorConfig(noise_std_n=0.5), plant)
    b = _sensor(SensorConfig(noise_std_n=0.5), plant)
    other = _sensor(SensorConfig(noise_std_n=0.5), plant, Node.FORCE_BOTTOM)
    ra = [a.convert(50.0) for _ in range(20)]
    assert ra == [b.convert(50.0) for _ in range(20)]
    assert ra != [other.convert(50.0) for _ in range(20)]  # the two sensors' noise is independent
    assert len(set(ra)) > 1
    quiet = _sensor(SensorConfig(noise_std_n=0.0), plant)
    assert len({quiet.convert(50.0) for _ in range(20)}) == 1
