"""A native CPU kernel for the LIF recurrence over K time steps, compiled at first use, with its BPTT backward.

:mod:`dock.train.snn` runs a layer's recurrence (its module docstring has the equations) as ~5 torch operations per
time step forward and ~13 backward, each a pass over a [B, N] slab, plus dtype conversions around the bfloat16
spike products. Here each neuron's state stays in registers while the kernel walks its K time steps, so one
layer costs one pass over the current (read) and the spikes (write), forward, and one pass over the stored
membranes, the incoming spike gradient and the outgoing current gradient, backward.

Same arithmetic as the torch path, operation for operation, so spikes and membranes are bit-identical:

* forward, per step: ``x = H[t−1]·keep; x = x·β; H[t] = x + I[t]; keep = (H[t] ≤ V_th); S[t] = 1 − keep``,
  with ``I[t] = float(c[t]) + b`` when the current arrives as a bfloat16 product c plus a float32 bias b;
* backward, per step from t = K−1 down: ``d = (|H[t] − V_th|·k + 1)²; g = g + ∂L/∂S[t] / d;
  ∂L/∂I[t] = g; ∂L/∂β += g·(keep[t]·H[t−1]); g = (g·keep[t])·β``.

Each is a separately rounded IEEE float32 operation: the kernel is built with ``-ffp-contract=off`` and no
fast-math, so the compiler may vectorise but never fuses a multiply and an add into one rounding. Only the
reductions (∂L/∂β, ∂L/∂V_th, the bias gradient) are summed in another order (in float64 per block), which
changes them by float rounding only. bfloat16 outputs (spikes, exact 0/1; current gradients) are rounded to
nearest even, as ``Tensor.to(torch.bfloat16)`` does.

The kernel is plain C (no torch headers) built with the system's C compiler (``$CC`` or ``cc``, ``-O3
-march=native``, or the ``-march`` value ``$NEUREHAB_NATIVE_MARCH`` names, validated by
:func:`neuromorphic_coproc.native.march`: ``x86-64-v3`` is AVX2 without AVX-512) on first use, about 1.5 s of one core, and kept in :func:`cache_dir` under a name hashing
the source, the flags, the compiler and the CPU's flags, so later processes load it in a millisecond (where
the cache cannot be written, each process builds its own copy in a temporary directory). Where no compiler
is found or the build fails, :func:`library` returns None and :mod:`dock.train.snn` runs its torch implementation
instead, after one line on stderr saying why. :func:`set_enabled` switches the kernel off (the tests run
both paths against each other).

Large calls are split into one contiguous range of neurons per torch intra-op thread (``torch_threads``),
run side by side (ctypes releases the GIL); each range sums its own reductions and the ranges' sums are
added in a fixed order, so results depend on the thread count only through those sums' rounding.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

from neuromorphic_coproc import native as native_build

_SOURCE = r"""
#include <stdint.h>
#include <string.h>
#include <math.h>

#define BLK 64  /* neurons per block: their state (membrane, keep mask) stays in registers / L1 */

static inline float bf2f(uint16_t v) { uint32_t u = (uint32_t)v << 16; float f; memcpy(&f, &u, sizeof f); return f; }

/* float32 -> bfloat16, round to nearest even; NaN -> quiet NaN (as c10::BFloat16) */
static inline uint16_t f2bf(float f) {
    uint32_t u; memcpy(&u, &f, sizeof u);
    uint32_t r = (u + 0x7FFFu + ((u >> 16) & 1u)) >> 16;
    return (u & 0x7FFFFFFFu) > 0x7F800000u ? (uint16_t)0x7FC0u : (uint16_t)r;
}

/* CUR_BF16: the current is a bf16 product to widen and add the bias to; SAVE: store H[0..K]; SPK_BF16: bf16 spikes.
   cur_stride: n, or 0 for a current held constant over the K steps. */
static inline __attribute__((always_inline)) void fwd(
    const void *cur, int64_t cur_stride, const float *bias, int64_t n_feat, const float *mem0, float beta, float th,
    int K, int64_t n, int64_t lo, int64_t hi, float *mems, float *h_final, void *spikes, const int CUR_BF16,
    const int SAVE, const int SPK_BF16)
{
    for (int64_t i0 = lo; i0 < hi; i0 += BLK) {
        const int m = hi - i0 < BLK ? (int)(hi - i0) : BLK;
        float h[BLK], keep[BLK], bb[BLK];
        for (int j = 0; j < m; ++j) {
            h[j] = mem0 ? mem0[i0 + j] : 0.0f;
            keep[j] = h[j] <= th ? 1.0f : 0.0f;
            bb[j] = CUR_BF16 ? bias[(i0 + j) % n_feat] : 0.0f;
            if (SAVE) mems[i0 + j] = h[j];
        }
        for (int t = 0; t < K; ++t) {
            const int64_t src = t * cur_stride + i0;
            const int64_t dst = (int64_t)t * n + i0;
            for (int j = 0; j < m; ++j) {
                const float in = CUR_BF16 ? bf2f(((const uint16_t *)cur)[src + j]) + bb[j]
                                          : ((const float *)cur)[src + j];
                float x = h[j] * keep[j];
                x = x * beta;
                x = x + in;
                h[j] = x;
                const float k = x <= th ? 1.0f : 0.0f;
                keep[j] = k;
                if (SPK_BF16) ((uint16_t *)spikes)[dst + j] = k != 0.0f ? (uint16_t)0 : (uint16_t)0x3F80u;
                else ((float *)spikes)[dst + j] = 1.0f - k;
                if (SAVE) mems[dst + n + j] = x;
            }
        }
        for (int j = 0; j < m; ++j) h_final[i0 + j] = h[j];
    }
}

/* Neurons lo..hi-1 of n (a thread's share). flags: 1 current is a bf16 product (+ bias), 2 save membranes,
   4 spikes in bf16 */
void lif_forward(const void *cur, int64_t cur_stride, const float *bias, int64_t n_feat, const float *mem0,
                 float beta, float th, int K, int64_t n, int64_t lo, int64_t hi, float *mems, float *h_final,
                 void *spikes, int flags)
{
#define FWD(F) case F: fwd(cur, cur_stride, bias, n_feat, mem0, beta, th, K, n, lo, hi, mems, h_final, spikes, \
                           (F) & 1, ((F) >> 1) & 1, ((F) >> 2) & 1); break;
    switch (flags & 7) { FWD(0) FWD(1) FWD(2) FWD(3) FWD(4) FWD(5) FWD(6) FWD(7) }
#undef FWD
}

/* GSPK_BF16: the spike gradient is bf16; GCUR_BF16: write the current gradient in bf16 (else float32).
   constant: the current was held over the K steps, so its gradient is summed over them into gcur [n]. */
static inline __attribute__((always_inline)) void bwd(
    const float *mems, const void *gspk, const float *gfinal, float beta, float th, float slope, int K, int64_t n,
    int64_t lo, int64_t hi, int constant, int64_t n_feat, void *gcur, double *gbias, float *gmem0, double *sums,
    const int GSPK_BF16, const int GCUR_BF16)
{
    double gb_tot = 0.0, gs_tot = 0.0;
    for (int64_t i0 = lo; i0 < hi; i0 += BLK) {
        const int m = hi - i0 < BLK ? (int)(hi - i0) : BLK;
        float g[BLK], acc[BLK], gbl[BLK], gsl[BLK], gbias_l[BLK];
        for (int j = 0; j < m; ++j) {
            g[j] = gfinal ? gfinal[i0 + j] : 0.0f;
            acc[j] = 0.0f; gbl[j] = 0.0f; gsl[j] = 0.0f; gbias_l[j] = 0.0f;
        }
        for (int t = K - 1; t >= 0; --t) {
            const float *hp_row = mems + (int64_t)t * n + i0;
            const float *ht_row = hp_row + n;
            const int64_t at = (int64_t)t * n + i0;
            for (int j = 0; j < m; ++j) {
                const float hp = hp_row[j];
                const float k = hp <= th ? 1.0f : 0.0f;
                float d = ht_row[j] - th;
                d = fabsf(d);
                d = d * slope;
                d = d + 1.0f;
                d = d * d;
                const float go = GSPK_BF16 ? bf2f(((const uint16_t *)gspk)[at + j]) : ((const float *)gspk)[at + j];
                const float gs = go / d;
                gsl[j] += gs;
                const float gg = g[j] + gs;
                acc[j] = acc[j] + gg;
                if (!constant) {
                    if (GCUR_BF16) ((uint16_t *)gcur)[at + j] = f2bf(gg);
                    else ((float *)gcur)[at + j] = gg;
                }
                gbl[j] += gg * (hp * k);
                g[j] = (gg * k) * beta;
            }
        }
        for (int j = 0; j < m; ++j) {
            if (gmem0) gmem0[i0 + j] = g[j];
            if (constant) ((float *)gcur)[i0 + j] = acc[j];
            else if (gbias) gbias[(i0 + j) % n_feat] += acc[j];
            gb_tot += gbl[j];
            gs_tot += gsl[j];
        }
    }
    sums[0] = gb_tot;  /* dL/dbeta, before clamp's mask */
    sums[1] = -gs_tot; /* dL/dV_th */
}

/* Neurons lo..hi-1 of n; gbias [n_feat] and sums [2] are this share's own (the caller adds the shares).
   flags: 1 spike gradient in bf16, 2 current gradient in bf16 */
void lif_backward(const float *mems, const void *gspk, const float *gfinal, float beta, float th, float slope,
                  int K, int64_t n, int64_t lo, int64_t hi, int constant, int64_t n_feat, void *gcur, double *gbias,
                  float *gmem0, double *sums, int flags)
{
#define BWD(F) case F: bwd(mems, gspk, gfinal, beta, th, slope, K, n, lo, hi, constant, n_feat, gcur, gbias, gmem0, \
                           sums, (F) & 1, ((F) >> 1) & 1); break;
    switch (flags & 3) { BWD(0) BWD(1) BWD(2) BWD(3) }
#undef BWD
}
"""

#: compiler flags: vectorise (-O3, this CPU's instructions) but keep every multiply and add separately rounded
CFLAGS = ("-O3", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared", "-std=c11")

_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_tried = False
_enabled = True
why_unavailable: str | None = None  # set when the build failed: the reason, for reports and tests
#: the flags of the loaded build (set by the build, or from the cache key's flags when loaded from the cache)
build_flags: tuple[str, ...] | None = None


def _compiler() -> str:
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        raise RuntimeError("no C compiler found ($CC, cc, gcc, clang)")
    return cc


def _cache_key(cc: str) -> str:
    """Source, flags, compiler and this CPU's flags (the build uses -march=native): any change, a new build."""
    try:
        lines = Path("/proc/cpuinfo").read_text(errors="replace").splitlines()
        cpu = next((line for line in lines if line.startswith("flags")), "")
    except OSError:
        cpu = ""
    text = "\0".join((_SOURCE, " ".join(CFLAGS), _march_flag(), os.path.realpath(cc), str(os.stat(cc).st_mtime_ns),
                      cpu, sys.platform))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _march_flag() -> str:
    """``-march=…`` from ``$NEUREHAB_NATIVE_MARCH`` (default native); a malformed value: RuntimeError, one line."""
    try:
        return f"-march={native_build.march()}"
    except native_build.BadMarch as exc:
        raise RuntimeError(str(exc)) from None


def _build(cc: str, out: Path) -> None:
    """Compile :data:`_SOURCE` to the shared library ``out`` (written under a temporary name, then renamed)."""
    with tempfile.TemporaryDirectory(prefix="neurehab-lif-") as tmp:
        src = Path(tmp) / "lif.c"
        src.write_text(_SOURCE)
        lib = Path(tmp) / "liblif.so"
        error = ""
        for arch in ((_march_flag(),), ()):  # -march=native is unknown to some compilers and targets
            proc = subprocess.run([cc, *CFLAGS, *arch, "-o", str(lib), str(src), "-lm"], capture_output=True, text=True,
                                  timeout=300)
            if proc.returncode == 0:
                global build_flags
                build_flags = (*CFLAGS, *arch)
                break
            error = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
        else:
            raise RuntimeError(f"{cc} failed: {error}")
        out.parent.mkdir(parents=True, exist_ok=True)
        staged = out.with_name(f".{out.name}.{os.getpid()}")
        shutil.copyfile(lib, staged)
        os.replace(staged, out)  # atomic: a concurrent process sees the old file or the whole new one


def _load(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    vp, f32, i32, i64 = ctypes.c_void_p, ctypes.c_float, ctypes.c_int, ctypes.c_int64
    lib.lif_forward.argtypes = [vp, i64, vp, i64, vp, f32, f32, i32, i64, i64, i64, vp, vp, vp, i32]
    lib.lif_forward.restype = None
    lib.lif_backward.argtypes = [vp, vp, vp, f32, f32, f32, i32, i64, i64, i64, i32, i64, vp, vp, vp, vp, i32]
    lib.lif_backward.restype = None
    return lib


def cache_dir() -> Path:
    """Where built kernels are kept between processes: ``$NEUREHAB_CACHE`` or ``$XDG_CACHE_HOME/neurehab``."""
    if os.environ.get("NEUREHAB_CACHE"):
        return Path(os.environ["NEUREHAB_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "neurehab"


def _open() -> ctypes.CDLL:
    cc = _compiler()
    # a -march other than native in the name, so that its builds and the native one do not remove each other
    arch = _march_flag().removeprefix("-march=")
    prefix = "liblif-" if arch == "native" else f"liblif-{arch}-"
    cached = cache_dir() / f"{prefix}{_cache_key(cc)}.so"
    if not cached.exists():
        try:
            _build(cc, cached)
            for stale in cached.parent.glob(f"{prefix}*.so"):  # builds of older sources (best effort)
                if stale != cached and (arch != "native" or len(stale.name) == len(cached.name)):
                    stale.unlink(missing_ok=True)
        except OSError:  # cache not writable: build into a temporary directory for this process only
            with tempfile.TemporaryDirectory(prefix="neurehab-lif-") as tmp:
                _build(cc, Path(tmp) / "liblif.so")
                return _load(Path(tmp) / "liblif.so")  # stays mapped once its file is gone
    global build_flags
    if build_flags is None:  # loaded from the cache: its name hashes these flags (a build that fell back to no
        # -march, for a compiler that lacks the value, is not told apart: it is the baseline ISA, lower still)
        build_flags = (*CFLAGS, _march_flag())
    return _load(cached)


def library() -> ctypes.CDLL | None:
    """The compiled kernel, built on first call; None where it cannot be built or :func:`set_enabled` is off."""
    global _lib, _tried, why_unavailable
    if not _enabled:
        return None
    if _tried:
        return _lib
    with _lock:
        if not _tried:
            try:
                _lib = _open()
            except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                why_unavailable = str(exc)
                print(f"dock.train.lif_kernel: native LIF kernel unavailable ({why_unavailable}); "
                      "using the slower torch implementation", file=sys.stderr)
            finally:
                _tried = True
    return _lib


def set_enabled(on: bool) -> bool:
    """Use the native kernel where it applies (default) or always the torch path; returns the previous setting."""
    global _enabled
    previous, _enabled = _enabled, bool(on)
    return previous


def applies(current: torch.Tensor, *float32: torch.Tensor | None) -> bool:
    """Whether the kernel takes these: a contiguous CPU float32 or bfloat16 ``current`` and contiguous CPU
    float32 others (None allowed), and the kernel is built."""
    if current.device.type != "cpu" or current.dtype not in (torch.float32, torch.bfloat16):
        return False
    if not current.is_contiguous():
        return False
    for t in float32:
        if t is not None and (t.device.type != "cpu" or t.dtype != torch.float32 or not t.is_contiguous()):
            return False
    return library() is not None


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def forward(current: torch.Tensor, bias: torch.Tensor | None, mem0: torch.Tensor | None, beta: float, threshold: float,
            steps: int, constant: bool, save: bool, spike_dtype: torch.dtype
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """(spikes [K, B, N] in ``spike_dtype``, final membrane [B, N], membranes H[0..K] [K+1, B, N] if ``save``).

    ``current`` is [K, B, N] (or [B, N] held for ``steps`` steps when ``constant``): float32, or a bfloat16
    product to which ``bias`` [N] (float32) is added after widening. ``mem0`` [B, N] float32, or None for zeros.
    """
    lib = library()
    assert lib is not None
    shape = tuple(current.shape) if constant else tuple(current.shape[1:])
    n = math.prod(shape)
    bf16_product = current.dtype == torch.bfloat16
    if bf16_product and bias is None:
        raise ValueError("a bfloat16 current comes with its float32 bias")
    spikes = torch.empty((steps,) + shape, dtype=spike_dtype)
    h_final = torch.empty(shape, dtype=torch.float32)
    mems = torch.empty((steps + 1,) + shape, dtype=torch.float32) if save else None
    flags = int(bf16_product) | int(save) << 1 | int(spike_dtype == torch.bfloat16) << 2
    args = (current.data_ptr(), 0 if constant else n, _ptr(bias if bf16_product else None), shape[-1], _ptr(mem0),
            beta, threshold, steps, n)
    outs = (_ptr(mems), h_final.data_ptr(), spikes.data_ptr(), flags)
    _run([lambda lo=lo, hi=hi: lib.lif_forward(*args, lo, hi, *outs) for lo, hi in _shares(n, steps)])
    return spikes, h_final, mems


def backward(mems: torch.Tensor, grad_spikes: torch.Tensor, grad_final: torch.Tensor | None, beta: float,
             threshold: float, slope: float, constant: bool, current_dtype: torch.dtype, want_bias: bool,
             want_mem0: bool) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, float, float]:
    """(∂L/∂current in ``current_dtype``, ∂L/∂bias [N] or None, ∂L/∂H[0] or None, ∂L/∂β, ∂L/∂V_th).

    ``mems`` is what :func:`forward` saved, ``grad_spikes`` [K, B, N] float32 or bfloat16. ∂L/∂β is before
    clamp(β, 0, 1)'s mask. A constant current's gradient is summed over the K steps ([B, N], float32).
    """
    lib = library()
    assert lib is not None
    steps = mems.shape[0] - 1
    shape = tuple(mems.shape[1:])
    n = math.prod(shape)
    g_cur = torch.empty(shape if constant else (steps,) + shape, dtype=torch.float32 if constant else current_dtype)
    shares = _shares(n, steps)
    g_bias = torch.zeros(len(shares), shape[-1], dtype=torch.float64) if want_bias and not constant else None
    g_mem0 = torch.empty(shape, dtype=torch.float32) if want_mem0 else None
    sums = torch.zeros(len(shares), 2, dtype=torch.float64)
    flags = int(grad_spikes.dtype == torch.bfloat16) | int(not constant and current_dtype == torch.bfloat16) << 1
    args = (mems.data_ptr(), grad_spikes.data_ptr(), _ptr(grad_final), beta, threshold, slope, steps, n)
    jobs = [lambda s=s, lo=lo, hi=hi: lib.lif_backward(*args, lo, hi, int(constant), shape[-1], g_cur.data_ptr(),
                                                       _ptr(None if g_bias is None else g_bias[s]), _ptr(g_mem0),
                                                       sums[s].data_ptr(), flags)
            for s, (lo, hi) in enumerate(shares)]
    _run(jobs)
    g_bias_f = None if g_bias is None else g_bias.sum(0).to(torch.float32)
    total = sums.sum(0)
    return g_cur, g_bias_f, g_mem0, float(total[0]), float(total[1])


#: below this many neuron-steps a call runs on the calling thread (a thread hand-off costs ~50 µs)
PARALLEL_MIN_WORK = 1 << 19
_BLOCK = 64  # the kernel's BLK: shares start on block boundaries
_pool: ThreadPoolExecutor | None = None
_pool_size = 0


def _forget_pool() -> None:
    global _pool, _pool_size
    _pool, _pool_size = None, 0  # a forked child has the pool object but none of its threads


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _shares(n: int, steps: int) -> list[tuple[int, int]]:
    """Split neurons 0..n−1 into one contiguous range per torch intra-op thread (one range for small work)."""
    workers = torch.get_num_threads() if n * steps >= PARALLEL_MIN_WORK else 1
    blocks = -(-n // _BLOCK)
    workers = max(1, min(workers, blocks))
    cuts = [min(n, (blocks * k // workers) * _BLOCK) for k in range(workers + 1)]
    return [(lo, hi) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]


def _run(jobs: list) -> None:
    """Run the kernel calls: the first on this thread, the others on a pool (ctypes releases the GIL)."""
    global _pool, _pool_size
    if len(jobs) == 1:
        jobs[0]()
        return
    if _pool is None or _pool_size < len(jobs) - 1:
        if _pool is not None:
            _pool.shutdown(wait=False)
        _pool_size = len(jobs) - 1
        _pool = ThreadPoolExecutor(max_workers=_pool_size, thread_name_prefix="lif")
    futures = [_pool.submit(job) for job in jobs[1:]]
    jobs[0]()
    for f in futures:
        f.result()
