"""``neurehab coproc import-nir``: a NIR graph (ours or another stack's) as a signed actor image.

Usage::

    neurehab coproc import-nir GRAPH.nir --out actor.img --key dock.key [--quant int8|float32]
        [--calibration OBS.npy | --input-range X] [--dt DT] [--time-steps T]

The graph is read and checked by :func:`neuromorphic_coproc.nir_graph.graph_to_spec` (a node the chip cannot
run is refused with its name and why), then packed and signed by the one image builder. int8 images take their
input scale from ``--calibration`` (observations, an ``.npy`` array of shape (N, obs_dim)) or
``--input-range``, else the quantiser's default. Exit codes: 0 written, 1 graph refused, 2 usage error
(a missing file or key).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from neuromorphic_coproc.errors import CoprocError, KeyFormatError, NirError
from neuromorphic_coproc.files import MAX_FILE_BYTES, UserFileError, read_regular_file
from neuromorphic_coproc.image import ImageVersion, build_image, format_for
from neuromorphic_coproc.keys import SigningKey, key_id_hex
from neuromorphic_coproc.nir_graph import graph_to_spec, read_graph
from neuromorphic_coproc.quant import Quantisation, calibration_array

PROG = "neurehab coproc import-nir"


def import_nir(graph_path: str | Path, out: str | Path, key: str | Path, quant: Quantisation = Quantisation.INT8, *,
               calibration: np.ndarray | None = None, input_range: float | None = None, dt: float | None = None,
               time_steps: int | None = None, version: ImageVersion = ImageVersion()) -> dict[str, Any]:
    """Read the NIR file at ``graph_path``, build and sign its image at ``out``; returns a summary.

    Raises :class:`NirError` for a graph the chip cannot run, :class:`KeyFormatError` / ``OSError`` for the key."""
    key = Path(key)
    if not key.is_file():
        raise FileNotFoundError(f"dock key {str(key)!r} does not exist; make one with 'neurehab keygen --out {key}'")
    signing_key = SigningKey.from_file(key)  # before any work: a bad key fails at once
    spec = graph_to_spec(read_graph(graph_path), dt=dt, time_steps=time_steps)
    if calibration is not None:
        calibration = calibration_array(calibration, spec.obs_dim)  # QuantisationError naming what is wrong
    data = build_image(spec, quant, signing_key, version=version, calibration=calibration, input_range=input_range)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(data)
    return {"image": str(out), "bytes": len(data), "quant": quant.value, "obs_dim": spec.obs_dim,
            "act_dim": spec.act_dim, "hidden": list(spec.hidden), "neuron": spec.neuron.value, "T": spec.T,
            "tau": spec.tau, "readout": spec.readout.value,
            "early_exit": None if spec.early_exit is None else spec.early_exit.as_json(),
            "format_version": format_for(spec), "key_id": key_id_hex(signing_key.public_key),
            "metadata": dict(spec.metadata)}


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text} must be a positive number")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return v


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Build a signed actor image from a NIR graph.")
    p.add_argument("file", type=Path, help="NIR graph (.nir, from neurehab export --format nir or another stack)")
    p.add_argument("--out", type=Path, required=True, help="image file to write")
    p.add_argument("--key", type=Path, required=True, help="the dock's private key (from 'neurehab keygen')")
    p.add_argument("--quant", choices=[q.value for q in Quantisation], default=Quantisation.INT8.value,
                   help=f"default {Quantisation.INT8.value}")
    cal = p.add_mutually_exclusive_group()
    cal.add_argument("--calibration", type=Path, default=None, metavar="OBS.npy",
                     help="int8: observations (N, obs_dim) whose range the input scale covers")
    cal.add_argument("--input-range", type=_positive_float, default=None, help="int8: max |x'| the input scale covers")
    p.add_argument("--dt", type=_positive_float, default=None,
                   help="the time step the graph's τ and R were written for (default: the graph's neurehab.dt, else 1e-4)")
    p.add_argument("--time-steps", type=_positive_int, default=None, metavar="T",
                   help="time steps per RL step where the graph carries no neurehab.T")
    return p


def import_nir_main(argv: list[str]) -> int:
    """Entry point of ``neurehab coproc import-nir``."""
    ns = _parser().parse_args(argv)
    try:
        calibration = None
        if ns.calibration is not None:
            try:  # read as a user file first: a FIFO or device must not block np.load
                raw = read_regular_file(ns.calibration, "--calibration", MAX_FILE_BYTES)
                calibration = np.load(io.BytesIO(raw), allow_pickle=False)
            except UserFileError as exc:
                print(f"{PROG}: error: {exc}", file=sys.stderr)
                return 2
            except (OSError, ValueError, EOFError) as exc:
                print(f"{PROG}: error: --calibration {str(ns.calibration)!r} is not a readable .npy array ({exc})", file=sys.stderr)
                return 2
        summary = import_nir(ns.file, ns.out, ns.key, Quantisation(ns.quant), calibration=calibration,
                             input_range=ns.input_range, dt=ns.dt, time_steps=ns.time_steps)
    except NirError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    except (KeyFormatError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except CoprocError as exc:  # a network the int8 formats cannot hold, or an image the builder refuses
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(import_nir_main(sys.argv[1:]))
