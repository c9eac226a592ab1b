"""``--isa avx2``: run a benchmark as an AVX2-only CPU, *emulated* on this one, and record it as such.

The issue's second CPU kind is an AMD EPYC with AVX2 only. Where only a wider CPU is at hand (AVX-512, AMX),
:func:`apply` caps the vector instructions every library of the benchmark may use at AVX2, through the switches
each reads when it loads, so it must run before numpy or torch is imported: it reads ``--isa`` from
``sys.argv`` by hand (as :func:`benchmarks.record.pin_blas_threads` reads ``--threads``), sets :data:`CAPS`
in the environment and re-executes the script (the same interpreter and arguments) once, so that the
process that measures started with them:

* numpy's own SIMD loops: ``NPY_DISABLE_CPU_FEATURES`` (numpy 2.4's groups above AVX2: ``X86_V4``,
  ``AVX512_ICL``, ``AVX512_SPR`` — disabling ``X86_V4`` alone leaves ``AVX512_ICL`` found — and the older
  numpy's AVX-512 names, which 2.4 ignores); numpy's BLAS: ``OPENBLAS_CORETYPE=Haswell``;
* torch's ATen kernels: ``ATEN_CPU_CAPABILITY=avx2``; its oneDNN: ``ONEDNN_MAX_CPU_ISA`` (and the older
  ``DNNL_MAX_CPU_ISA``) ``=AVX2``; its MKL: ``MKL_ENABLE_INSTRUCTIONS=AVX2``;
* the project's C kernels (``neuromorphic_coproc.native``, ``dock.train.lif_kernel``):
  ``NEUREHAB_NATIVE_MARCH=x86-64-v3`` (AVX2, FMA, BMI; no AVX-512).

The cap changes the instructions, not the chip: caches, memory, clock and the scalar core stay this CPU's,
so an emulated figure is not the AVX2-only machine's figure, only this chip's with its vector units narrowed.
It is recorded so: :func:`recorded_cpu` gives the kind ``<vendor>-<family>-avx2-emulated`` (e.g.
``amd-epyc-avx2-emulated``, never the native kind's name, so its files never overwrite the native kind's),
``vector_extensions`` the ones left usable, and an ``"emulated"`` field saying what was capped, the chip's
own kind and extensions, and that the microarchitecture is this chip's.

Before its figures are written the benchmark calls :func:`verify`, which checks in the running process that
the cap took effect where it can be seen — numpy's found SIMD features (none above AVX2), OpenBLAS's core
(not an AVX-512 one), torch's ATen capability (``AVX2``, when torch is loaded), oneDNN's ISA (its verbose
header, in a child with the same environment, when torch is loaded), the flags and the disassembly (no
``zmm`` register) of the loaded C kernels — and :func:`refuse` turns a failed check into one line on stderr and
exit status 1, no figures written. MKL cannot be asked which code path it runs on an AMD CPU: its switch is
recorded, not verified. Without ``--isa`` (or with ``--isa native``) a run is the native kind's, and one where
a cap is set in the environment all the same is refused (its figures would be recorded under the wrong kind).

Standard library only (numpy and torch are only looked at once the benchmark has loaded them).
"""

from __future__ import annotations

import ctypes
import enum
import os
import shutil
import subprocess
import sys
from typing import Any

from benchmarks.record import cpu_kind


class Isa(enum.Enum):
    """The vector ISA a benchmark runs with: this CPU's own, or capped at AVX2 (emulating an AVX2-only CPU)."""

    NATIVE = "native"
    AVX2 = "avx2"


class IsaError(Exception):
    """A bad ``--isa`` value, a cap this CPU cannot emulate, or a cap that did not take effect: one line."""


#: The environment variable the re-executed process is marked with (the cap it runs under).
MARK = "NEUREHAB_BENCH_ISA"
#: The AVX-512 groups numpy 2.4 dispatches to (numpy ≥ 2.4 names, then the older numpy's AVX-512 names).
NUMPY_AVX512 = ("X86_V4", "AVX512_ICL", "AVX512_SPR", "AVX512F", "AVX512CD", "AVX512_KNL", "AVX512_KNM",
                "AVX512_SKX", "AVX512_CLX", "AVX512_CNL")
#: The environment each cap sets (the variables each library reads at load).
CAPS: dict[Isa, dict[str, str]] = {
    Isa.AVX2: {
        "NPY_DISABLE_CPU_FEATURES": " ".join(NUMPY_AVX512),
        "OPENBLAS_CORETYPE": "Haswell",
        "ATEN_CPU_CAPABILITY": "avx2",
        "ONEDNN_MAX_CPU_ISA": "AVX2",
        "DNNL_MAX_CPU_ISA": "AVX2",
        "MKL_ENABLE_INSTRUCTIONS": "AVX2",
        "NEUREHAB_NATIVE_MARCH": "x86-64-v3",
    },
}
#: The variables that cap an ISA; a native-kind run refuses any of these (OPENBLAS_CORETYPE is recorded
#: instead: shells and tox set it to pick a BLAS core, and :func:`verify` reports the core it picked).
CAP_VARS = ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA",
            "MKL_ENABLE_INSTRUCTIONS", "NEUREHAB_NATIVE_MARCH")
#: numpy SIMD groups allowed under the AVX2 cap (X86_V3 is AVX2 + FMA3 + F16C + BMI; older names alike).
NUMPY_AVX2_OK = ("SSE", "SSE2", "SSE3", "SSSE3", "SSE41", "POPCNT", "SSE42", "AVX", "F16C", "XOP", "FMA4", "FMA3",
                 "AVX2", "X86_V2", "X86_V3")
#: OpenBLAS cores that use AVX-512 (anything else it picks on x86-64 is AVX2 or narrower).
OPENBLAS_AVX512 = ("skylakex", "cooperlake", "sapphirerapids")


def parse(argv: list[str]) -> Isa:
    """``--isa VALUE`` / ``--isa=VALUE`` from ``argv`` (default native); :class:`IsaError` on a bad value."""
    value = None
    for i, a in enumerate(argv):
        if a == "--isa":
            if i + 1 >= len(argv):
                raise IsaError("--isa needs a value: native or avx2")
            value = argv[i + 1]
        elif a.startswith("--isa="):
            value = a.split("=", 1)[1]
    if value is None:
        return Isa.NATIVE
    try:
        return Isa(value)
    except ValueError:
        raise IsaError(f"--isa {value!r}: give native or avx2") from None


def add_argument(parser: Any) -> None:
    """The ``--isa`` option (read earlier by :func:`apply`; declared so that ``--help`` shows it)."""
    parser.add_argument("--isa", choices=[i.value for i in Isa], default=Isa.NATIVE.value,
                        help="avx2: cap numpy, OpenBLAS, torch (ATen, oneDNN, MKL) and the C kernels at AVX2 and record "
                             "the run as this CPU's kind '-avx2-emulated' (default native)")


def environment_for(isa: Isa, environ: dict[str, str]) -> dict[str, str] | None:
    """The environment to re-execute with, or None when ``environ`` already has the cap (and its mark).
    :class:`IsaError` for a native run with a cap set, or a cap this CPU cannot emulate."""
    if isa is Isa.NATIVE:
        capped = [f"{v}={environ[v]}" for v in CAP_VARS if environ.get(v) and not (
            v == "NEUREHAB_NATIVE_MARCH" and environ[v] == "native")]
        if environ.get(MARK) and environ[MARK] != Isa.NATIVE.value:
            capped.append(f"{MARK}={environ[MARK]}")
        if capped:
            raise IsaError(f"{', '.join(capped)} set in the environment: a native-kind run would record capped figures "
                           "under this CPU's own kind; unset them, or pass --isa avx2")
        return None
    wanted = {**CAPS[isa], MARK: isa.value}
    if all(environ.get(k) == v for k, v in wanted.items()):
        return None
    return {**environ, **wanted}


def apply(argv: list[str] | None = None, cpuinfo: str | None = None) -> Isa:
    """Read ``--isa`` from ``argv`` (default ``sys.argv``) and, for a cap, re-execute the script with it set
    (once: the re-executed process finds it set and goes on). Call before numpy or torch is imported. A bad
    value, a cap this CPU lacks (``--isa avx2`` without avx2) or a native run with a cap in the environment:
    one line on stderr, exit status 2."""
    args = sys.argv if argv is None else argv
    try:
        isa = parse(args[1:])
        if isa is Isa.AVX2 and "avx2" not in cpu_kind(cpuinfo)["vector_extensions"]:
            raise IsaError("--isa avx2: this CPU has no avx2 (nothing to cap to); run without --isa")
        env = environment_for(isa, dict(os.environ))
    except IsaError as exc:
        print(f"{os.path.basename(args[0])}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if env is not None:
        loaded = [m for m in ("numpy", "torch") if m in sys.modules]
        if loaded:  # a programming error of the caller, not the user's: the cap would not reach them
            raise RuntimeError(f"benchmarks.isa.apply called after {', '.join(loaded)} loaded")
        sys.stdout.flush()
        sys.stderr.flush()
        # the interpreter's own options too (sys.orig_argv: -X, -W, -m ...) when re-executing this process's argv
        cmd = [sys.executable, *(sys.orig_argv[1:] if argv is None else args)]
        os.execve(sys.executable, cmd, env)
    return isa


def active(environ: dict[str, str] | None = None) -> Isa:
    """The cap this process was started with (its :data:`MARK`), native when none."""
    value = (os.environ if environ is None else environ).get(MARK, Isa.NATIVE.value)
    try:
        return Isa(value)
    except ValueError:
        return Isa.NATIVE


def emulated_kind(cpu: dict[str, Any], isa: Isa) -> dict[str, Any]:
    """``cpu`` (:func:`benchmarks.record.cpu_kind`) as recorded for a run capped at ``isa``: the kind
    ``<vendor>-<family>-<isa>-emulated``, the extensions left usable, and ``"emulated"``: what was capped and
    that the microarchitecture is still this chip's. ``cpu`` itself for :attr:`Isa.NATIVE`."""
    if isa is Isa.NATIVE:
        return cpu
    base = cpu["kind"].rsplit("-", 1)[0] if "-" in cpu["kind"] else ""
    usable = [f for f in cpu["vector_extensions"] if f == "avx2"]
    return {
        **cpu,
        "kind": "-".join(x for x in (base, isa.value, "emulated") if x),
        "vector_extensions": usable,
        "emulated": {
            "isa": isa.value,
            "native_kind": cpu["kind"],
            "native_vector_extensions": cpu["vector_extensions"],
            "capped": dict(CAPS[isa]),
            "microarchitecture": f"this chip's ({cpu['model']}): caches, memory, clock and scalar core are not "
                                 f"emulated; only the vector instructions are capped at {isa.value}",
        },
    }


def recorded_cpu(cpuinfo: str | None = None) -> dict[str, Any]:
    """The CPU kind a benchmark records: :func:`benchmarks.record.cpu_kind`, or its emulated kind under a cap."""
    return emulated_kind(cpu_kind(cpuinfo), active())


# ------------------------------------------------------------------------------------------ verification
def _numpy_found() -> list[str] | None:
    np_core = sys.modules.get("numpy._core._multiarray_umath") or sys.modules.get("numpy.core._multiarray_umath")
    if np_core is None:
        return None
    feats, dispatch = np_core.__cpu_features__, np_core.__cpu_dispatch__
    return [f for f in dispatch if feats.get(f)]


def _openblas_core() -> str | None:
    """The core OpenBLAS picked (``openblas_get_corename`` of the OpenBLAS the process has mapped)."""
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ln.split()[-1].startswith("/")})
    except OSError:
        return None
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename64_",
                     "openblas_get_corename"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return (fn() or b"").decode(errors="replace")
    return None


#: A child with the benchmark's environment: one oneDNN primitive (a ReLU on a oneDNN tensor: a bfloat16
#: product would leave oneDNN once ATen is capped), its verbose header on stdout.
_ONEDNN_PROBE = ("import torch\nwith torch.backends.mkldnn.verbose(torch.backends.mkldnn.VERBOSE_ON):\n"
                 "    torch.relu(torch.zeros(1, 8, 4, 4).to_mkldnn())\n")


def _onednn_isa() -> str | None:
    try:
        out = subprocess.run([sys.executable, "-c", _ONEDNN_PROBE], capture_output=True, text=True, timeout=120,
                             env=dict(os.environ))
    except (OSError, subprocess.SubprocessError):
        return None
    for line in out.stdout.splitlines():
        if ",cpu,isa:" in line:
            return line.split(",cpu,isa:", 1)[1].strip()
    return None


def _zmm_instructions(path: str) -> int | None:
    """How many instructions of the shared library at ``path`` name a zmm register (None: no objdump / file)."""
    objdump = shutil.which("objdump")
    if objdump is None or not os.path.exists(path):
        return None
    try:
        out = subprocess.run([objdump, "-d", "--no-show-raw-insn", path], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return sum("%zmm" in line for line in out.stdout.splitlines()) if out.returncode == 0 else None


def verify(isa: Isa | None = None) -> dict[str, Any]:
    """What the running process uses, and whether it keeps to the cap ``isa`` (default :func:`active`):
    ``{"isa", "numpy_found", "openblas_core", "torch_capability", "onednn_isa", "native", "lif_kernel",
    "mkl_enable_instructions", "problems"}``; ``problems`` is empty when the cap took effect (always for
    :attr:`Isa.NATIVE`). Libraries the benchmark has not loaded are None (a C kernel not loaded: nothing ran)."""
    isa = active() if isa is None else isa
    out: dict[str, Any] = {"isa": isa.value, "problems": []}
    problems: list[str] = out["problems"]
    found = out["numpy_found"] = _numpy_found()
    out["openblas_core"] = core = _openblas_core()
    torch = sys.modules.get("torch")
    out["torch_capability"] = cap = torch.backends.cpu.get_cpu_capability() if torch is not None else None
    out["onednn_isa"] = dnn = _onednn_isa() if torch is not None and isa is not Isa.NATIVE else None
    out["mkl_enable_instructions"] = os.environ.get("MKL_ENABLE_INSTRUCTIONS")
    kernels: dict[str, Any] = {}
    native = sys.modules.get("neuromorphic_coproc.native")
    info = native.build_info() if native is not None else None
    if info is not None:
        kernels["native"] = {**info, "zmm_instructions": _zmm_instructions(str(info["path"]))}
    lif = sys.modules.get("dock.train.lif_kernel")
    if lif is not None and lif._lib is not None:
        kernels["lif_kernel"] = {"flags": list(lif.build_flags or ())}
    out["native"], out["lif_kernel"] = kernels.get("native"), kernels.get("lif_kernel")
    if isa is Isa.NATIVE:
        return out
    march = f"-march={CAPS[isa]['NEUREHAB_NATIVE_MARCH']}"
    if found is None:
        problems.append("numpy is not loaded")
    elif [f for f in found if f not in NUMPY_AVX2_OK]:
        problems.append(f"numpy still finds {', '.join(f for f in found if f not in NUMPY_AVX2_OK)}")
    if core is not None and core.lower() in OPENBLAS_AVX512:
        problems.append(f"OpenBLAS runs its {core} (AVX-512) core")
    if cap is not None and cap != "AVX2":
        problems.append(f"torch's ATen capability is {cap}, not AVX2")
    if torch is not None and dnn is None:
        problems.append("oneDNN's ISA could not be read (its verbose header)")
    elif dnn is not None and ("512" in dnn or "AMX" in dnn.upper()):
        problems.append(f"oneDNN runs {dnn}")
    for name, k in kernels.items():
        flags = k["flags"]
        if not any(f == march for f in flags) and any(f.startswith("-march") for f in flags):
            problems.append(f"{name} C kernels built with {' '.join(f for f in flags if f.startswith('-march'))}")
        if k.get("zmm_instructions"):
            problems.append(f"{name} C kernels hold {k['zmm_instructions']} zmm (AVX-512) instructions")
    return out


def refuse(check: dict[str, Any], script: str) -> None:
    """Exit with one line (status 1) when ``check`` (:func:`verify`) found the cap not in effect."""
    if check["problems"]:
        print(f"{script}: the --isa {check['isa']} cap did not take effect ({'; '.join(check['problems'])}): "
              "no figures recorded", file=sys.stderr)
        raise SystemExit(1)
