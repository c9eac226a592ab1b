"""Native kernels for int8 images: the spike-driven currents and the LIF recurrence of one RL step, in C.

The numpy emulator (:mod:`neuromorphic_coproc.emulator`) forms a layer's K input currents as a BLAS product of
the (K, m) 0/1 spike train with ``Wᵀ`` (m, n) over every row active at *some* step (about 5× the additions
at paper size), after gathering those rows, and runs the recurrence as ~7 numpy calls per time step. For
int8 images the kernels below replace both, and layer 1's product:

* ``spike_currents_f32`` / ``spike_currents_f64``: ``cur[t] = 2^F · Σ_{i : s[t, i] = 1} Wqᵀ[i] + b``:
  exactly the rows that fired, from the int8 weights (a quarter of the float32 rows' bytes), summed in int16
  runs added into int32 sums, then the post-scale and the bias add of :meth:`Emulator._currents`;
* ``layer1_f32`` / ``layer1_f64``: layer 1's held current (:meth:`Emulator._layer1_int`'s product, rounding
  shift, bias and clip after the input's rounding) in one call instead of five numpy operations;
* ``recur_f32`` / ``recur_f64``: the K time steps of :meth:`Emulator._recur` (decay with rounding, reset,
  clip with its saturation count, threshold, spikes) in the membrane's own type, counting each step's spikes
  and nonzero membranes as it goes (the counters ``Emulator._account`` would otherwise take in numpy). The
  neuron loop is written once with decay, reset and clip as compile-time constants and branch-free (the
  reset flag widened to the membrane's type before the select: a select on a byte load kept gcc 12 from
  vectorising the loop), so the compiler vectorises it (``-fopt-info-vec`` says so).

Exactness: every value involved is an integer (or an integer times a power of two) that its type holds
exactly — the emulator's module docstring bounds them (partial sums below 2^24, ``H · βq / 4096`` in 53
bits) — so each operation is exact and its result is numpy's, whatever the order of addition: the counters,
actions and membranes are bit-identical (tested against the numpy path and against
:class:`~neuromorphic_coproc.quant.IntegerReference`, whose tests run on this path). The one difference is
the sign of a zero: a neuron that receives no spike at a step gets +0.0 where BLAS may form −0.0 (0 times a
negative weight); they compare equal and every later operation treats them alike. float32 images keep numpy
(a different order of addition would change their rounding). The emulator hands the kernels its buffers'
addresses, taken once (:func:`address`): the buffers never move.

Built on first use with the system's C compiler (``$CC`` or ``cc``; ``-O3 -march=native -ffp-contract=off``)
into a cache directory named by a hash of the source, flags, compiler and CPU flags (``$NEUREHAB_CACHE`` or
``~/.cache/neurehab``; a temporary directory where that cannot be written). Where there is no compiler or
the build fails, :func:`library` returns None and the emulator keeps numpy; ``NEUREHAB_NATIVE=0`` switches it
off. Standard library (ctypes) plus numpy only, as the rest of this package.

``NEUREHAB_NATIVE_MARCH`` (default ``native``) is the ``-march`` value of the build: ``x86-64-v3`` builds the
kernels for AVX2 without AVX-512 (``benchmarks/coproc.py --isa avx2`` emulates an AVX2-only CPU with it), any
other value gcc knows (``x86-64-v4``, ``znver3``, ``haswell``) likewise. It is part of the cache key, so each
value gets its own build. :func:`march` validates it: a compiler's CPU name (letters, digits, ``.``, ``_``,
``-``; starting with a letter or digit; at most 64 characters); anything else — a space, a quote, a ``;`` —
is refused with one line naming the value, and the emulator keeps numpy, as for a failed build (the value
is one argv element of the compiler's command in any case: no shell ever sees it). :func:`build_flags` is the
command's flags, :func:`build_info` the loaded build's.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

__all__ = ["library", "address", "spike_currents", "layer1", "recur", "enabled", "set_enabled", "march", "build_flags",
           "build_info", "MARCH_ENV", "BadMarch"]

_SOURCE = r"""
#include <stdint.h>
#include <string.h>
#include <stddef.h>
#include <math.h>

/* cur[t, :] = (T)(float32(sum) * scale [* post]) + bias, sum = the sum of wt[i, :] over the i with
   fired[t, i] != 0, t < k (row-major, contiguous), from the int8 weights (a quarter of the float32 rows'
   bytes): Emulator._currents' float32 product, its power-of-two post-scale and its bias add in the membrane's
   type T, in that order. scale and post are powers of two (post 1: none). The rows are summed in int16 (twice
   the lanes of int32 per vector add) in runs of at most ROWS16 rows, |sum| <= 128 * 255 = 32640 < 2^15, and
   each run is added into the int32 sums: the same integers. tmp holds n int32 and then n int16
   (n + (n + 1) / 2 int32). */
#define ROWS16 255
#define SPIKE_CURRENTS(NAME, T)                                                                            \
void NAME(const uint8_t *fired, int k, int m, const int8_t *restrict wt, int n, float scale, float post,    \
          const T *restrict bias, T *restrict cur, int32_t *restrict tmp) {                                 \
    int16_t *restrict t16 = (int16_t *)(tmp + n);                                                            \
    for (int t = 0; t < k; ++t) {                                                                            \
        memset(tmp, 0, sizeof(int32_t) * (size_t)n);                                                         \
        memset(t16, 0, sizeof(int16_t) * (size_t)n);                                                         \
        int run = 0;                                                                                         \
        const uint8_t *f = fired + (size_t)t * (size_t)m;                                                    \
        for (int i = 0; i < m; ++i) {                                                                        \
            if (f[i]) {                                                                                      \
                const int8_t *restrict w = wt + (size_t)i * (size_t)n;                                       \
                for (int j = 0; j < n; ++j) t16[j] = (int16_t)(t16[j] + w[j]);                               \
                if (++run == ROWS16) {                                                                       \
                    for (int j = 0; j < n; ++j) { tmp[j] += t16[j]; t16[j] = 0; }                            \
                    run = 0;                                                                                 \
                }                                                                                            \
            }                                                                                                \
        }                                                                                                    \
        T *restrict out = cur + (size_t)t * (size_t)n;                                                       \
        if (post != 1.0f)                                                                                    \
            for (int j = 0; j < n; ++j) out[j] = (T)(((float)(tmp[j] + t16[j]) * scale) * post) + bias[j];   \
        else                                                                                                 \
            for (int j = 0; j < n; ++j) out[j] = (T)((float)(tmp[j] + t16[j]) * scale) + bias[j];            \
    }                                                                                                        \
}
SPIKE_CURRENTS(spike_currents_f32, float)
SPIKE_CURRENTS(spike_currents_f64, double)

/* K time steps of an int8 layer's recurrence (Emulator._recur's operations, in the membrane's type T):
   H[t+1] = floor(H[t]*beta + 1/2) + I[t] (decay) or H[t] + I[t]; reset: H[t+1] = I[t] where fired[t]
   (from t = 0 with the SLeaky carry, else t >= 1); clip to +-maxv counting |H| > maxv (clip); then
   fired[t+1] = H[t+1] > thr and spikes[t] = fired[t+1]; nspk[t] = the spikes of step t and nact[t] = the
   nonzero membranes H[t+1] (the emulator's counters, which it would otherwise count again in numpy). Every
   value is an integer or a dyadic exact in T, so each operation is exact and the result is numpy's. */
/* Layer 1's held current of an int8 image (Emulator._layer1_int after the input's rounding and clip): the
   exact integer product i = W xs in double (|partial sums| < 2^53, so any order of addition gives numpy's
   BLAS result, up to the sign of a zero), the rounding shift floor(i * shift + 1/2) when shifted, + bias, the
   clip to +-maxv counting |i| > maxv (clip), then out = i in the membrane's type T. Returns the count. */
#define LAYER1(NAME, T)                                                                                    \
int64_t NAME(const double *restrict w, const float *restrict xs, int n, int m, double shift, int shifted,   \
             const T *restrict bias, int clip, double maxv, T *restrict out) {                             \
    int64_t sat = 0;                                                                                         \
    for (int i = 0; i < n; ++i) {                                                                            \
        const double *wi = w + (size_t)i * (size_t)m;                                                        \
        double v = 0.0;                                                                                      \
        for (int j = 0; j < m; ++j) v += wi[j] * (double)xs[j];                                              \
        if (shifted) v = floor(v * shift + 0.5);                                                             \
        v += (double)bias[i];                                                                                \
        if (clip) {                                                                                          \
            sat += (v < 0 ? -v : v) > maxv;                                                                  \
            v = v < -maxv ? -maxv : (v > maxv ? maxv : v);                                                   \
        }                                                                                                    \
        out[i] = (T)v;                                                                                       \
    }                                                                                                        \
    return sat;                                                                                              \
}
LAYER1(layer1_f32, float)
LAYER1(layer1_f64, double)
/* One time step over the n neurons, with decay, reset and clip as compile-time constants (each call below
   passes literals, so the compiler makes eight branch-free loops it can vectorise). The operations and their
   order per neuron are those of Emulator._recur. */
#define RECUR(NAME, T, FLOOR)                                                                              \
static inline __attribute__((always_inline)) void NAME##_step(                                              \
        const T *restrict hp, T *restrict ht, const T *restrict c, const uint8_t *restrict fp,              \
        uint8_t *restrict fn, float *restrict sp, const T *restrict thr, int n, T beta, T maxv,             \
        const int decay, const int reset, const int clip, int64_t *out) {                                    \
    int32_t s = 0, fired_n = 0, active_n = 0;                                                                \
    for (int j = 0; j < n; ++j) {                                                                            \
        T v;                                                                                                 \
        if (decay) {                                                                                         \
            v = (T)(hp[j] * beta);                                                                           \
            v = FLOOR((T)(v + (T)0.5));                                                                      \
            v = (T)(v + c[j]);                                                                               \
        } else {                                                                                             \
            v = (T)(hp[j] + c[j]);                                                                           \
        }                                                                                                    \
        if (reset) {                                                                                         \
            T r = (T)fp[j]; /* the flag widened first: a select on a byte load does not vectorise */         \
            v = r != 0 ? c[j] : v;                                                                           \
        }                                                                                                    \
        if (clip) {                                                                                          \
            T a = v < 0 ? -v : v;                                                                            \
            s += a > maxv;                                                                                   \
            v = v < -maxv ? -maxv : (v > maxv ? maxv : v);                                                   \
        }                                                                                                    \
        ht[j] = v;                                                                                           \
        int32_t f = v > thr[j];                                                                              \
        fn[j] = (uint8_t)f;                                                                                  \
        sp[j] = (float)f;                                                                                    \
        fired_n += f;                                                                                        \
        active_n += v != 0;                                                                                  \
    }                                                                                                        \
    out[0] = s; out[1] = fired_n; out[2] = active_n;                                                         \
}                                                                                                            \
void NAME(T *h, uint8_t *fired, float *spikes, const T *cur, int cur_rows, const T *thr, int n, int k,       \
          double beta, int decay, int carry, int clip, double maxv, int64_t *sat, int64_t *nspk,             \
          int64_t *nact) {                                                                                   \
    const T b = (T)beta, mx = (T)maxv;                                                                       \
    if (carry)                                                                                               \
        for (int j = 0; j < n; ++j) fired[j] = h[j] > thr[j];                                                \
    for (int t = 0; t < k; ++t) {                                                                            \
        const T *c = cur_rows ? cur + (size_t)t * n : cur;                                                   \
        const T *hp = h + (size_t)t * n;                                                                     \
        T *ht = h + (size_t)(t + 1) * n;                                                                     \
        const uint8_t *fp = fired + (size_t)t * n;                                                           \
        uint8_t *fn = fired + (size_t)(t + 1) * n;                                                           \
        float *sp = spikes + (size_t)t * n;                                                                  \
        int reset = carry || t;                                                                              \
        int64_t out[3];                                                                                      \
        switch ((decay ? 4 : 0) | (reset ? 2 : 0) | (clip ? 1 : 0)) {                                        \
        case 0: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 0, 0, 0, out); break;                      \
        case 1: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 0, 0, 1, out); break;                      \
        case 2: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 0, 1, 0, out); break;                      \
        case 3: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 0, 1, 1, out); break;                      \
        case 4: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 1, 0, 0, out); break;                      \
        case 5: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 1, 0, 1, out); break;                      \
        case 6: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 1, 1, 0, out); break;                      \
        default: NAME##_step(hp, ht, c, fp, fn, sp, thr, n, b, mx, 1, 1, 1, out); break;                     \
        }                                                                                                    \
        if (sat) sat[t] = out[0];                                                                            \
        nspk[t] = out[1];                                                                                    \
        nact[t] = out[2];                                                                                    \
    }                                                                                                        \
}
RECUR(recur_f32, float, floorf)
RECUR(recur_f64, double, floor)
"""
_FLAGS = ("-O3", "-ffp-contract=off", "-fno-fast-math", "-shared", "-fPIC", "-lm")  # and -march (build_flags)
#: The environment variable naming the build's ``-march`` value (default ``native``).
MARCH_ENV = "NEUREHAB_NATIVE_MARCH"
_MARCH = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


class BadMarch(ValueError):
    """``NEUREHAB_NATIVE_MARCH`` is not a compiler CPU name; the message is one line naming the value."""


def march(environ: dict[str, str] | None = None) -> str:
    """The ``-march`` value of the build: ``$NEUREHAB_NATIVE_MARCH`` (``environ``, default ``os.environ``), else
    ``native``. Raises :class:`BadMarch` on a value that is not a compiler CPU name (see the module docstring)."""
    value = (os.environ if environ is None else environ).get(MARCH_ENV)
    if value is None or value == "":
        return "native"
    if not _MARCH.fullmatch(value):
        raise BadMarch(f"{MARCH_ENV}={value!r} is not a -march value (letters, digits, '.', '_', '-', starting with "
                       "a letter or digit, at most 64 characters): set it to e.g. native or x86-64-v3, or unset it")
    return value


def build_flags(environ: dict[str, str] | None = None) -> tuple[str, ...]:
    """The compiler flags of the build (``-march`` from :func:`march`); raises :class:`BadMarch` as it does."""
    return (_FLAGS[0], f"-march={march(environ)}", *_FLAGS[1:])


_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_built: dict[str, object] | None = None
_tried = False
_enabled = os.environ.get("NEUREHAB_NATIVE", "1") != "0"


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return line
    except OSError:
        pass
    return ""


def _cache_dirs() -> list[Path]:
    env = os.environ.get("NEUREHAB_CACHE")
    dirs = [Path(env)] if env else []
    dirs.append(Path.home() / ".cache" / "neurehab")
    return dirs


def _build() -> ctypes.CDLL | None:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        print("neuromorphic_coproc: no C compiler found ($CC, cc): int8 currents use numpy", file=sys.stderr)
        return None
    global _built
    try:
        flags = build_flags()
    except BadMarch as exc:
        print(f"neuromorphic_coproc: {exc}; int8 currents use numpy", file=sys.stderr)
        return None
    key = hashlib.sha256("\0".join([_SOURCE, *flags, cc, _cpu_flags()]).encode()).hexdigest()[:16]
    name = f"spike_accumulate-{key}.so"
    for d in _cache_dirs():
        path = d / name
        if path.exists():
            try:
                lib = ctypes.CDLL(str(path))
            except OSError:
                continue
            _built = {"flags": list(flags), "path": str(path)}
            return lib
    for d in [*_cache_dirs(), Path(tempfile.mkdtemp(prefix="neurehab-native-"))]:
        try:
            d.mkdir(parents=True, exist_ok=True)
            src = d / f"spike_accumulate-{key}.{os.getpid()}.c"
            tmp = d / f"{name}.{os.getpid()}.tmp"
            src.write_text(_SOURCE)
            done = subprocess.run([cc, *flags, "-o", str(tmp), str(src)], capture_output=True, text=True, timeout=120)
            src.unlink(missing_ok=True)
            if done.returncode != 0:
                print(f"neuromorphic_coproc: building the native spike accumulation failed ({cc}: "
                      f"{done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}): "
                      "int8 currents use numpy", file=sys.stderr)
                return None
            os.replace(tmp, d / name)  # atomic: a process beside this one loads a whole file or none
            lib = ctypes.CDLL(str(d / name))
            _built = {"flags": list(flags), "path": str(d / name)}
            return lib
        except (OSError, subprocess.SubprocessError):
            continue
    return None


def library() -> ctypes.CDLL | None:
    """The loaded kernel (built on first call), or None where it cannot be built or is switched off."""
    global _lib, _tried
    if not _enabled:
        return None
    if not _tried:
        with _lock:
            if not _tried:
                lib = _build()
                if lib is not None:
                    for f8 in (lib.spike_currents_f32, lib.spike_currents_f64):
                        f8.restype = None
                        f8.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_int,
                                       ctypes.c_float, ctypes.c_float, ctypes.c_void_p, ctypes.c_void_p,
                                       ctypes.c_void_p]
                    for l1 in (lib.layer1_f32, lib.layer1_f64):
                        l1.restype = ctypes.c_int64
                        l1.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_double,
                                       ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_void_p]
                    for rec in (lib.recur_f32, lib.recur_f64):
                        rec.restype = None
                        rec.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                        ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_double,
                                        ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_void_p,
                                        ctypes.c_void_p, ctypes.c_void_p]
                _lib = lib
                _tried = True
    return _lib


def build_info() -> dict[str, object] | None:
    """The loaded build's compiler flags and file (``{"flags": [...], "path": ...}``), None before
    :func:`library` has loaded one (or where none builds)."""
    return None if _built is None else dict(_built)


def enabled() -> bool:
    return _enabled


def set_enabled(on: bool) -> None:
    """Use the kernel (when it builds) or not, for emulators made after this call (the tests compare both)."""
    global _enabled
    _enabled = bool(on)


def address(a: np.ndarray) -> int:
    """The address of ``a``'s first element (the emulator reads it once per buffer: its buffers never move)."""
    return int(a.__array_interface__["data"][0])


def spike_currents(lib: ctypes.CDLL, double: bool, fired: int, k: int, m: int, wt: int, n: int, scale: float,
                   post: float, bias: int, cur: int, tmp: int) -> None:
    """``cur[t] = (scale · Σ_i fired[t, i] · wt[i]) · post + bias`` for t < k (float32 product and post-scale,
    the bias add in ``cur``'s type), on addresses (:func:`address`) of C-contiguous arrays: ``fired`` (k, m)
    bool, ``wt`` (m, n) int8, ``bias`` (n,) and ``cur`` (≥ k, n) float32 (``double`` False) or float64,
    ``tmp`` (n + (n + 1) // 2,) int32 scratch (int32 sums, then int16 partial sums); ``scale`` and ``post``
    powers of two (``post`` 1.0: none)."""
    (lib.spike_currents_f64 if double else lib.spike_currents_f32)(fired, k, m, wt, n, scale, post, bias, cur, tmp)


def layer1(lib: ctypes.CDLL, double: bool, w: int, xs: int, n: int, m: int, shift: float, bias: int, clip: bool,
           maxv: float, out: int) -> int:
    """Layer 1's held current of an int8 image into ``out`` (the C source's ``layer1``), on the addresses of
    C-contiguous arrays: ``w`` (n, m) float64, ``xs`` (m,) float32 (the rounded, clipped input), ``bias`` and
    ``out`` (n,) float32 (``double`` False) or float64; ``shift`` < 1 applies the rounding shift. Returns the
    clipped count (0 without ``clip``)."""
    return (lib.layer1_f64 if double else lib.layer1_f32)(w, xs, n, m, shift, int(shift < 1.0), bias, int(clip), maxv,
                                                          out)


def recur(lib: ctypes.CDLL, double: bool, h: int, fired: int, spikes: int, cur: int, cur_rows: bool, thr: int, n: int,
          k: int, beta: float, decay: bool, carry: bool, maxv: float, sat: int | None, nspk: int, nact: int) -> None:
    """An int8 layer's ``k`` time steps in place (``Emulator._recur``'s operations; see the C source), on the
    addresses of C-contiguous arrays: ``h`` (≥ k+1, n) float32 (``double`` False) or float64, ``fired``
    (≥ k+1, n) bool, ``spikes`` (≥ k, n) float32, ``cur`` (n,) held (``cur_rows`` False) or (≥ k, n) per step and
    ``thr`` (n,) in ``h``'s dtype, ``sat`` a (k,) int64 array's or None (no clipping); ``nspk`` and ``nact``
    (≥ k,) int64 get each step's spikes and nonzero membranes."""
    (lib.recur_f64 if double else lib.recur_f32)(h, fired, spikes, cur, int(cur_rows), thr, n, k, beta, int(decay),
                                                 int(carry), int(sat is not None), maxv, sat, nspk, nact)
