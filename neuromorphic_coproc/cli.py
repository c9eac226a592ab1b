"""``neurehab coproc info``: an actor image's header, network, verification result and fit to a chip profile.

Usage::

    neurehab coproc info FILE [--trusted-key PUBKEY ...] [--profile NAME|PATH] [--json]

Trusted keys: ``--trusted-key`` (repeatable; ``KEY.pub`` files from ``neurehab keygen``), else the files
listed in the environment variable ``NEUREHAB_TRUSTED_KEYS`` (:data:`~neuromorphic_coproc.keys.TRUSTED_KEYS_ENV`,
separated by ``os.pathsep``). Without any, ``info`` checks the signature against the image's own key only and
says so: ``verified: signature valid, signer not checked``.

Running an image closed-loop in an environment (``neurehab coproc run``) lives in the dock
(:mod:`dock.image.closed_loop`): the chip knows nothing of the task, and this package imports no environment.
Exit codes: 0 success, 1 image refused (or not fitting the profile), 2 usage error.
"""

from __future__ import annotations

import argparse
import enum
import json
import sys
from pathlib import Path
from typing import Any

from neuromorphic_coproc.errors import CoprocError, ImageError, KeyFormatError, ProfileError
from neuromorphic_coproc.files import read_regular_file
from neuromorphic_coproc.image import describe, load_image, verify_image
from neuromorphic_coproc.keys import key_id_hex, trusted_keys
from neuromorphic_coproc.profiles import default_profile, load_profile


class Verification(enum.Enum):
    """What ``info`` could establish about an image's signature."""

    TRUSTED = "signature valid, signer trusted"
    SIGNER_NOT_CHECKED = "signature valid, signer not checked"
    REFUSED = "refused"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="neurehab coproc info", description="Show an image's header, network, verification result and fit.")
    p.add_argument("file", type=Path, help="actor image (from neurehab export)")
    p.add_argument("--trusted-key", action="append", default=[], type=Path, metavar="PUBKEY", help="trusted public key file (repeatable)")
    p.add_argument("--profile", default=None, help="chip profile name or YAML path (default: loihi for int8, reference-fp32 for float32)")
    p.add_argument("--json", action="store_true", help="print JSON")
    return p


def _describe_network(net: Any) -> dict[str, Any]:
    desc = describe(net)  # the image's own network description, one place
    out = {k: desc[k] for k in ("obs_dim", "act_dim", "hidden", "neuron", "T", "tau")}
    out["early_exit"] = desc.get("early_exit")  # format 2 or 3; None: every RL step after the first runs tau
    out["readout"] = net.readout.value  # format 3 carries RATE; a format-1/2 image reads LAST
    return out


def _info(ns: argparse.Namespace) -> int:
    data = read_regular_file(ns.file, "image")
    keys = trusted_keys(ns.trusted_key)
    report: dict[str, Any] = {"file": str(ns.file), "size": len(data)}
    try:
        header, digest, pub = verify_image(data, keys if keys else None)
        image = load_image(data, keys if keys else None, None)
    except ImageError as exc:
        report["verified"] = Verification.REFUSED.value
        report["error"] = str(exc)
        _emit(ns, report)
        return 1
    report.update(
        verified=(Verification.TRUSTED if keys else Verification.SIGNER_NOT_CHECKED).value,
        format_version=header.format_version,
        image_version=str(header.version),
        quant=header.quant.value,
        per_channel=header.per_channel,
        sha256=image.sha256.hex(),  # the file's: the one identity (LoadedImage.sha256)
        payload_sha256=digest.hex(),
        key_id=key_id_hex(pub),
    )
    if not keys:
        report["note"] = "no --trusted-key (or NEUREHAB_TRUSTED_KEYS): anyone could have signed this image"
    profile = load_profile(ns.profile) if ns.profile is not None else default_profile(image.quant)
    report["network"] = _describe_network(image.network)
    report["description"] = image.description
    report["profile"] = profile.name
    try:
        profile.check(image.shape)
        report["fits_profile"] = True
        layer_cores, dec_cores = profile.mapping(image.shape)
        report["cores"] = {"layers": list(layer_cores), "decoder": dec_cores}
    except ImageError as exc:
        report["fits_profile"] = False
        report["error"] = str(exc)
    _emit(ns, report)
    return 0 if report["fits_profile"] else 1


def _emit(ns: argparse.Namespace, report: dict[str, Any]) -> None:
    if ns.json:
        print(json.dumps(report, indent=2, default=str))
        return
    for key, value in report.items():
        if isinstance(value, dict):
            print(f"{key}:")
            for k, v in value.items():
                print(f"  {k}: {v}")
        else:
            print(f"{key}: {value}")


def info_main(argv: list[str]) -> int:
    """Entry point of ``neurehab coproc info``."""
    ns = _parser().parse_args(argv)
    try:
        return _info(ns)
    except ImageError as exc:
        print(f"neurehab coproc info: {exc}", file=sys.stderr)
        return 1
    except (KeyFormatError, ProfileError, OSError, CoprocError) as exc:
        print(f"neurehab coproc info: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(info_main(sys.argv[1:]))
