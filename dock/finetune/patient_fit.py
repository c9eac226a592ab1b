"""The patient's torque profile, fitted from a wheelchair's uploaded telemetry (KENV and DENV actors).

**Reconstruction** (the paper's τ_p = r·F_net − τ_pg). The cuff's load cells give the device-on-arm interaction
torque r·(F_bottom − F_top) (:func:`envs.physics.interaction_torque_from_forces`). On the kinematic device the
stepper carries the arm, so that torque is what the arm needs minus what the patient gives:
r·(F_bottom − F_top) = τ_g + τ_i − τ_p, i.e. ::

    τ_p = r·F_net − τ_pg,   F_net = F_top − F_bottom,   τ_pg = −(τ_g + τ_i)
    τ_g = m·g·l·sin θ,      τ_i = ⅓·m·l²·(ω − ω_prev)/Δt,   ω = Δθ_step/Δt

(on DENV's pendulum τ_pg = −½·m·g·l·sin θ, the paper's own form; the kinematic device also holds the
arm's inertia, which the observation's static estimate leaves out and this reconstruction does not, because
the dock knows every commanded delay). Per telemetry record k of a repetition: θ_k from ``angle_deg``, Δt the
delay the stepper ran the k-th step with (record k−1's ``command`` interval), the exercise time
t_k = Σ_{j<k} Δt_j, and the session time: the sum of the earlier repetitions' times in the same boot (the
wheelchair's plant resets its patient clock at each boot, as KENV does on a seeded reset).

On DENV (:func:`dynamic_repetitions`) the wheelchair's observation already carries the reconstruction: record
k's observation holds θ_k/θ* (the step counter), τ_p,k/τ_ref (τ_p = r·F_net − τ_pg, the paper's form, computed
by the firmware from the cuff forces through :func:`envs.observation.dynamic_observation`) and the step
counter's speed over the last period θ̇̂_k/ω_unit; the exercise time is t_k = k·Δt (the 50 ms control period).

**Fit.** Every shape of :mod:`envs.patients` is fitted by robust least squares (``scipy.optimize.least_squares``,
soft-L1 loss: the load cells' noise, their ADC and their clamp at 0 N make outliers) with its own parameters,
Hill's ω_max, and one effort scale per repetition (the env draws one per reset). The shape with the lowest
BIC = n·ln(RSS/n) + p·ln n wins. The scales are then normalised to mean 1 (the env's draws have mean 1), so
the magnitudes E, A, R are the patient's mean; the jitter is √3 × the scales' standard deviation (the std of
U(1 − j, 1 + j) is j/√3), clipped to [0, 0.9].

**Fit error** (:func:`profile_error`): against a known true profile (a simulated patient), the RMS difference
of the two profiles' torques, both at scale 1, over the reconstructed (t, session time, θ, ω) points, in N·m
and relative to the true profile's RMS torque.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from envs.dynamic import DynamicConfig
from envs.kinematic import KinematicConfig
from envs.observation import MINIMUM_JERK_PEAK
from envs.patients import PatientKind, PatientProfile
from envs.replay import OBS_SPEED, OBS_TAU_P, OBS_THETA

#: Fewest reconstructed points a fit needs (a repetition is 750).
MIN_POINTS = 20
#: Most points the optimiser iterates on (the RSS that ranks the starts and shapes uses all of them).
FIT_POINTS = 500


class FitError(ValueError):
    """The telemetry cannot be fitted (too few usable records, not KENV telemetry)."""


def _vec(value: Any) -> list[float] | None:
    if value is None:
        return None
    if isinstance(value, str):
        value = json.loads(value)
    return [math.nan if x is None else float(x) for x in value]


@dataclass
class Repetition:
    """One repetition's records in step order (consecutive steps 0..n−1 from rest), with derived physics."""

    session: int
    repetition: int
    obs: np.ndarray          # (n, obs_dim) the actor's observations
    action: np.ndarray       # (n, act_dim) the actor's outputs (env units)
    delay_s: np.ndarray      # (n,) the delay the stepper ran the step after each record with
    theta: np.ndarray        # (n,) rad at each record
    force_top: np.ndarray    # (n,) N
    force_bottom: np.ndarray  # (n,) N
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))       # (n,) exercise time at each record
    omega: np.ndarray = field(default_factory=lambda: np.zeros(0))     # (n,) speed of the step that led here
    tau_p: np.ndarray = field(default_factory=lambda: np.zeros(0))     # (n,) reconstructed patient torque
    session_s: float = 0.0

    @property
    def steps(self) -> int:
        return len(self.delay_s)


def repetitions(rows: Iterable[Mapping[str, Any]], cfg: KinematicConfig | None = None) -> list[Repetition]:
    """Group telemetry rows (as :meth:`dock.station.store.Store.telemetry` yields them) into repetitions and reconstruct
    τ_p at every record (module docstring). A repetition keeps its records up to the first gap in ``step``,
    a record with a non-finite value, or a command that is not one forward step."""
    cfg = cfg or KinematicConfig()
    out: list[Repetition] = []
    session_clock: dict[int, float] = {}
    for (session, rep), recs in _grouped(rows):
        obs, act, delay, theta, ft, fb = [], [], [], [], [], []
        for i, r in enumerate(recs):
            o, a, c = _vec(r.get("obs")), _vec(r.get("action")), _vec(r.get("command"))
            vals = [r.get("angle_deg"), r.get("force_top_n"), r.get("force_bottom_n")]
            if (int(r["step"]) != i or o is None or a is None or c is None or len(c) != 2 or c[0] != 1
                    or any(v is None for v in vals) or not all(math.isfinite(x) for x in [*o, *a, *c, *vals])):
                break
            obs.append(o)
            act.append(a)
            delay.append(c[1] / 1e6)
            theta.append(math.radians(float(vals[0])))
            ft.append(float(vals[1]))
            fb.append(float(vals[2]))
        if not delay:
            continue
        r = Repetition(session, rep, np.asarray(obs, np.float32), np.asarray(act, np.float32), np.asarray(delay),
                       np.asarray(theta), np.asarray(ft), np.asarray(fb))
        r.session_s = session_clock.get(session, 0.0)
        session_clock[session] = r.session_s + float(r.delay_s.sum())
        _reconstruct(r, cfg)
        out.append(r)
    return out


def _grouped(rows: Iterable[Mapping[str, Any]]) -> list[tuple[tuple[int, int], list[Mapping[str, Any]]]]:
    """Telemetry rows by (session, repetition), each in step order; rows without a repetition are left out."""
    groups: dict[tuple[int, int], list[Mapping[str, Any]]] = {}
    for r in rows:
        if r.get("repetition") is None or r.get("step") is None:
            continue
        groups.setdefault((int(r["session"]), int(r["repetition"])), []).append(r)
    return [(key, sorted(recs, key=lambda r: int(r["step"]))) for key, recs in sorted(groups.items())]




def dynamic_repetitions(rows: Iterable[Mapping[str, Any]], cfg: DynamicConfig | None = None) -> list[Repetition]:
    """DENV telemetry rows grouped into repetitions, with θ, θ̇ and τ_p read from the observations (module
    docstring). A repetition keeps its records up to the first gap in ``step``, a record with a non-finite value,
    or an observation that is not DENV's (7 entries)."""
    cfg = cfg or DynamicConfig()
    tau_ref = cfg.arm.mass_kg * cfg.arm.gravity * cfg.arm.length_m
    speed_unit = MINIMUM_JERK_PEAK * cfg.target_angle_rad / cfg.exercise_duration_s
    out: list[Repetition] = []
    session_clock: dict[int, float] = {}
    for (session, rep), recs in _grouped(rows):
        obs, act = [], []
        for i, r in enumerate(recs):
            o, a = _vec(r.get("obs")), _vec(r.get("action"))
            if int(r["step"]) != i or o is None or a is None or len(o) != 7 or not all(math.isfinite(x) for x in [*o, *a]):
                break
            obs.append(o)
            act.append(a)
        if not obs:
            continue
        o = np.asarray(obs, np.float64)
        n = len(o)
        zeros = np.zeros(n)
        r = Repetition(session, rep, o.astype(np.float32), np.asarray(act, np.float32), np.full(n, cfg.dt_s),
                       o[:, OBS_THETA] * cfg.target_angle_rad, zeros, zeros)
        r.t_s = np.arange(n) * cfg.dt_s
        r.omega = o[:, OBS_SPEED] * speed_unit
        r.tau_p = o[:, OBS_TAU_P] * tau_ref
        r.session_s = session_clock.get(session, 0.0)
        session_clock[session] = r.session_s + n * cfg.dt_s
        out.append(r)
    return out


def _reconstruct(r: Repetition, cfg: KinematicConfig) -> None:
    arm, step = cfg.arm, cfg.stepper.step_rad
    n = r.steps
    dt = np.concatenate([[np.inf], r.delay_s[:-1]])  # Δt of the step that led to record k (none before record 0)
    omega = np.where(np.isfinite(dt), step / dt, 0.0)
    omega_prev = np.concatenate([[0.0], omega[:-1]])
    with np.errstate(invalid="ignore"):
        tau_i = np.where(np.isfinite(dt), arm.mass_kg * arm.length_m**2 / 3.0 * (omega - omega_prev) / dt, 0.0)
    tau_g = arm.mass_kg * arm.gravity * arm.length_m * np.sin(r.theta)
    r.tau_p = tau_g + tau_i - arm.cuff_lever_m * (r.force_bottom - r.force_top)
    r.omega = omega
    r.t_s = np.concatenate([[0.0], np.cumsum(r.delay_s)[: n - 1]])


# ------------------------------------------------------------------------------------------------ the model
def _window(theta: np.ndarray, a: float, b: float) -> np.ndarray:
    inside = (theta > a) & (theta < b)
    return np.where(inside, 0.5 - 0.5 * np.cos(2.0 * np.pi * (theta - a) / max(b - a, 1e-9)), 0.0)


def _shape(kind: PatientKind, p: np.ndarray, t: np.ndarray, session: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The profile at scale 1 before Hill's factor; ``p`` the shape's parameters (:data:`_PARAMS`)."""
    if kind is PatientKind.CONSTANT:
        return np.full_like(t, p[0])
    if kind is PatientKind.SINUSOIDAL:  # fitted as E + a·sin(2πft) + b·cos(2πft): A = √(a² + b²), φ = atan2(b, a)
        w = 2.0 * np.pi * p[3] * t
        return p[0] + p[1] * np.sin(w) + p[2] * np.cos(w)
    if kind is PatientKind.FATIGUE:
        return p[0] * (p[2] + (1.0 - p[2]) * np.exp(-session / p[1]))
    a, b = min(p[2], p[3]), max(p[2], p[3])
    return p[0] - p[1] * _window(theta, a, b)


def _hill(tau: np.ndarray, omega: np.ndarray, omega_max: float) -> np.ndarray:
    factor = np.where(omega <= 0.0, 1.0, np.maximum(0.0, 1.0 - omega / omega_max))
    return np.where(tau > 0.0, tau * factor, tau)


#: Per shape: parameter names (PatientProfile fields), lower and upper bounds, and starting points.
_PARAMS: dict[PatientKind, tuple[tuple[str, ...], tuple[float, ...], tuple[float, ...], list[tuple[float, ...]]]] = {
    PatientKind.CONSTANT: (("effort_nm",), (-30.0,), (30.0,), [(2.0,), (-2.0,)]),
    PatientKind.SINUSOIDAL: (("effort_nm", "sin_nm", "cos_nm", "frequency_hz"), (-30.0, -30.0, -30.0, 0.01),
                             (30.0, 30.0, 30.0, 5.0), [(2.0, 1.0, 1.0, f) for f in (0.1, 0.25, 0.5, 1.0)]),
    PatientKind.FATIGUE: (("effort_nm", "fatigue_time_s", "fatigue_floor"), (-30.0, 0.5, 0.0), (30.0, 1e4, 1.0),
                          [(4.0, tf, 0.3) for tf in (5.0, 30.0, 200.0)]),
    PatientKind.RESISTANCE: (("effort_nm", "resistance_nm", "resistance_start_rad", "resistance_end_rad"),
                             (-30.0, 0.0, 0.0, 0.0), (30.0, 30.0, math.pi / 2, math.pi / 2),
                             [(2.0, 4.0, a, b) for a, b in ((0.2, 0.7), (0.5, 1.0), (0.8, 1.3), (0.3, 1.3))]),
}


@dataclass(frozen=True)
class Points:
    """The reconstructed samples, flattened over repetitions."""

    rep: np.ndarray
    t: np.ndarray
    session: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    tau_p: np.ndarray

    @classmethod
    def of(cls, reps: list[Repetition]) -> Points:
        cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0)  # noqa: E731
        return cls(cat([np.full(r.steps, i) for i, r in enumerate(reps)]), cat([r.t_s for r in reps]),
                   cat([r.session_s + r.t_s for r in reps]), cat([r.theta for r in reps]), cat([r.omega for r in reps]),
                   cat([r.tau_p for r in reps]))


@dataclass(frozen=True)
class PatientFit:
    """The fitted profile and how well it explains the reconstructed torques."""

    profile: PatientProfile
    scales: tuple[float, ...]      # per repetition, normalised to mean 1
    rmse_nm: float                 # fitted model (with the scales) vs reconstructed τ_p
    points: int
    repetitions: int
    bic: dict[str, float]          # every shape tried

    def as_dict(self) -> dict[str, Any]:
        p = self.profile
        params = {"kind": p.kind.value, "omega_max_rad_s": p.omega_max_rad_s, "jitter": p.jitter}
        names = ("effort_nm", "amplitude_nm", "frequency_hz", "phase_rad") if p.kind is PatientKind.SINUSOIDAL else _PARAMS[p.kind][0]
        params.update({name: getattr(p, name) for name in names})
        return {"profile": params, "scales": list(self.scales), "rmse_nm": self.rmse_nm, "points": self.points,
                "repetitions": self.repetitions, "bic": self.bic}


#: Parameters in N·m: they carry the effort scale's gauge (rescaled when the scales are normalised to mean 1).
_MAGNITUDES = ("effort_nm", "amplitude_nm", "resistance_nm", "sin_nm", "cos_nm")


def _fit_kind(kind: PatientKind, pts: Points, n_reps: int) -> tuple[float, np.ndarray]:
    """(RSS over all points, parameters) of the best of the shape's starts; the search runs on at most
    :data:`FIT_POINTS` evenly strided points (a repetition's 750 records are far more than 4-8 parameters need)."""
    stride = max(1, len(pts.t) // FIT_POINTS)
    sub = Points(*(getattr(pts, f)[::stride] for f in ("rep", "t", "session", "theta", "omega", "tau_p")))

    names, lo, hi, starts = _PARAMS[kind]
    k = len(names)
    lo_all = np.array([*lo, 0.05] + [-2.0] * (n_reps - 1))
    hi_all = np.array([*hi, 20.0] + [2.0] * (n_reps - 1))

    def residual(x: np.ndarray, p: Points) -> np.ndarray:
        log_s = np.concatenate([[0.0], x[k + 1:]])  # repetition 0's scale is 1: the magnitudes carry the gauge
        tau = np.exp(log_s)[p.rep] * _shape(kind, x[:k], p.t, p.session, p.theta)
        return _hill(tau, p.omega, x[k]) - p.tau_p

    best: tuple[float, np.ndarray] | None = None
    for start in starts:
        x0 = np.clip(np.array([*start, 1.5] + [0.0] * (n_reps - 1)), lo_all + 1e-6, hi_all - 1e-6)
        sol = least_squares(residual, x0, args=(sub,), bounds=(lo_all, hi_all), loss="soft_l1", f_scale=1.0,
                            max_nfev=100, x_scale="jac")
        rss = float(np.sum(residual(sol.x, pts) ** 2))
        if best is None or rss < best[0]:
            best = (rss, sol.x)
    assert best is not None
    return best


def fit_patient(reps: list[Repetition], kinds: Iterable[PatientKind] = tuple(PatientKind)) -> PatientFit:
    """Fit every shape in ``kinds`` to the reconstructed torques and keep the best by BIC (module docstring)."""
    pts = Points.of(reps)
    n = len(pts.t)
    if n < MIN_POINTS:
        raise FitError(f"only {n} usable telemetry records (at least {MIN_POINTS} are needed to fit the patient); "
                       "run a session with the wheelchair and dock it first")
    bic: dict[str, float] = {}
    fits: dict[PatientKind, np.ndarray] = {}
    for kind in kinds:
        rss, x = _fit_kind(kind, pts, len(reps))
        p = len(_PARAMS[kind][0]) + 1 + len(reps) - 1
        bic[kind.value] = n * math.log(max(rss, 1e-12) / n) + p * math.log(n)
        fits[kind] = x
    kind = PatientKind(min(bic, key=bic.get))
    x = fits[kind]
    names = _PARAMS[kind][0]
    k = len(names)
    scales = np.exp(np.concatenate([[0.0], x[k + 1:]]))
    mean = float(scales.mean())
    values = dict(zip(names, (float(v) for v in x[:k])))
    for magnitude in _MAGNITUDES:
        if magnitude in values:
            values[magnitude] *= mean
    if kind is PatientKind.SINUSOIDAL:
        a, b = values.pop("sin_nm"), values.pop("cos_nm")
        values["amplitude_nm"], values["phase_rad"] = min(math.hypot(a, b), 30.0), math.atan2(b, a)
    if kind is PatientKind.RESISTANCE:  # the bounds let the optimiser cross the two ends; keep them ordered
        a, b = sorted((values["resistance_start_rad"], values["resistance_end_rad"]))
        values["resistance_start_rad"], values["resistance_end_rad"] = a, max(b, a + 1e-3)
    norm = scales / mean
    jitter = float(np.clip(math.sqrt(3.0) * float(norm.std()), 0.0, 0.9)) if len(norm) > 1 else 0.0
    profile = replace(PatientProfile(), kind=kind, omega_max_rad_s=float(x[k]), jitter=jitter, **values)
    model = _hill(norm[pts.rep] * _shape(kind, x[:k] * _magnitude_mask(kind, mean), pts.t, pts.session, pts.theta),
                  pts.omega, float(x[k]))
    rmse = float(np.sqrt(np.mean((model - pts.tau_p) ** 2)))
    return PatientFit(profile, tuple(float(s) for s in norm), rmse, n, len(reps), bic)


def _magnitude_mask(kind: PatientKind, mean: float) -> np.ndarray:
    names = _PARAMS[kind][0]
    return np.array([mean if n in _MAGNITUDES else 1.0 for n in names])


def profile_torque(profile: PatientProfile, pts: Points) -> np.ndarray:
    """``profile`` at scale 1 at every reconstructed point (the env's own :meth:`PatientProfile.torque`)."""
    return np.array([profile.torque(t, s, th, w) for t, s, th, w in zip(pts.t, pts.session, pts.theta, pts.omega)])


def profile_error(fitted: PatientProfile, true: PatientProfile, reps: list[Repetition]) -> dict[str, float]:
    """RMS difference between the two profiles (scale 1) over the reconstructed points: N·m and relative."""
    pts = Points.of(reps)
    a, b = profile_torque(fitted, pts), profile_torque(true, pts)
    rms_true = float(np.sqrt(np.mean(b**2)))
    rmse = float(np.sqrt(np.mean((a - b) ** 2)))
    return {"rmse_nm": rmse, "relative": rmse / rms_true if rms_true > 0 else math.nan, "true_rms_nm": rms_true}


def predicted_torque(fit: PatientFit, rep_index: int, t: float, session_s: float, theta: float, omega: float) -> float:
    """The fitted patient's torque in repetition ``rep_index`` (its own scale) at one instant."""
    return fit.profile.torque(t, session_s + t, theta, omega, fit.scales[rep_index])
