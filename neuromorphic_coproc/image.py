"""The signed actor image: layout, :func:`build_image` (dock side) and :func:`load_image` (device side).

Modelled on MCUboot's image header and TLV trailer; no pickles anywhere. All integers little-endian.

Layout::

    offset  size  header (32 bytes, struct "<IHHIIBBHIII")
    0       4     magic            0x4943524E  (the bytes b"NRCI")
    4       2     format_version   1, 2 or 3 (2: the description carries an early exit, 3: a readout; below)
    6       2     header_size      32
    8       4     payload_size     P
    12      4     flags            bit 0: int8 weights, bit 1: per-channel scales; other bits must be 0
    16      1+1+2+4  image version major, minor, revision, build (MCUboot's ih_ver)
    24      4     trailer_size     R
    28      4     reserved         0

    32      P     payload
                  u32 D, then D bytes of UTF-8 JSON (the network description, below), zero padding to a
                  16-byte boundary of the payload, then the arrays: raw little-endian C-order bytes, each
                  starting at a 16-byte boundary (relative to the first array), zero padding between,
                  none after the last.

    32+P    R     trailer (TLV area)
                  u16 magic 0x6907, u16 R (the whole trailer's length), then entries, each
                  u16 type, u16 length, value; exactly these three, in this order:
                  0x0010 SHA256   32 bytes  SHA-256 of header + payload
                  0x0002 PUBKEY   32 bytes  the signer's raw Ed25519 public key
                  0x0024 ED25519  64 bytes  Ed25519 signature of SIGNING_DOMAIN + the SHA-256 above

The signature covers a domain-separation prefix (:data:`SIGNING_DOMAIN`) followed by the digest, so a
dock key that also signs other messages (e.g. link authentication) can never be made to sign an image.

Network description (JSON object, exact key set; unknown keys are refused)::

    obs_dim, act_dim: int; hidden: [int, ...]; neuron: "leaky" | "sleaky"; T, tau: int;
    early_exit: {eps: number in [0, 2], m: int ≥ 1} | null     (format 2: required; 3: optional; 1: none);
    readout: "last" | "rate"                                  (format 3 only, optional: absent is "last");
    quant: "float32" | "int8"; per_channel: bool; input_exp: int (int8) or null (float32);
    layers: [{beta, threshold: float} + (int8 only) {beta_q, frac_bits: int, may_saturate: bool}, ...];
    arrays: [{name, dtype: "<f4" | "<i1" | "<i4", shape: [int, ...], offset: int}, ...];
    metadata: {str: str}

Arrays (name: dtype, shape) for layer i = 0..L-1 with h_i neurons and fan-in f_i:

    float32: layer{i}.weight <f4 (h_i, f_i), layer{i}.bias <f4 (h_i,)
             mean.weight / log_std.weight <f4 (act, h_L), mean.bias / log_std.bias <f4 (act,)
    int8:    layer{i}.weight <i1 (h_i, f_i), layer{i}.weight_scale <f4 (h_i,),
             layer{i}.bias_q <i4 (h_i,), layer{i}.threshold_q <i4 (h_i,)
             mean.weight / log_std.weight <i1 (act, h_L), mean.weight_scale / log_std.weight_scale <f4
             (act,), mean.bias / log_std.bias <f4 (act,)
    both:    action_scale, action_bias <f4 (act,), obs_offset, obs_scale <f4 (obs,)

Number formats of the int8 fields: :mod:`neuromorphic_coproc.quant`.

Format versions (only the description's keys differ)::

    format  adds                                               description keys beyond format 1's
    1       —                                                  —
    2       the adaptive early exit (network.EarlyExit)        early_exit (required; null: none)
    3       the decoders' readout (network.Readout)            readout, early_exit (both optional: last, none)

:func:`build_image` writes the lowest format that holds the network — 1 with neither (byte for byte what it
wrote before format 2 existed, so a device that reads only format 1 still loads it), 2 with an early exit,
3 with ``Readout.RATE`` (with or without an early exit) — and :func:`load_image` reads all three.

Checks of :func:`load_image`, in order (each failure raises the named :class:`ImageError` subclass):
size (≥ header) → magic → format version → header fields → size (header + payload + trailer = length)
→ trailer → hash → trusted key → signature → payload (parsed only now, after authentication) → shapes →
chip profile.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from neuromorphic_coproc.errors import (
    BadHeader,
    BadMagic,
    BadSignature,
    BadTrailer,
    HashMismatch,
    ImageError,
    MalformedPayload,
    ShapeMismatch,
    SizeMismatch,
    SpecError,
    UnsupportedVersion,
    UntrustedKey,
)
from neuromorphic_coproc.files import shown
from neuromorphic_coproc.keys import PUBLIC_KEY_SIZE, SIGNATURE_SIZE, SigningKey, key_id_hex
from neuromorphic_coproc.network import (
    EXIT_EPS_MAX,
    EXIT_M_MAX,
    HEADER_FIELDS,
    ActorHeader,
    HiddenLayer,
    NeuronKind,
    Readout,
    SpikingActorSpec,
)
from neuromorphic_coproc.profiles import ChipProfile, NetworkShape
from neuromorphic_coproc.quant import (
    BETA_ONE,
    MAX_FRAC_BITS,
    QuantisedDecoder,
    QuantisedLayer,
    QuantisedNetwork,
    Quantisation,
    quantise,
)

MAGIC: int = 0x4943524E
"""Header magic: the bytes ``b"NRCI"`` read as a little-endian u32."""
FORMAT_VERSION: int = 3
"""The newest format (3: the description may carry a readout)."""
SUPPORTED_VERSIONS: tuple[int, ...] = (1, 2, 3)
EARLY_EXIT_FORMAT: int = 2
"""The first format whose description holds ``early_exit``."""
READOUT_FORMAT: int = 3
"""The first format whose description holds ``readout``."""
#: metadata keys the dock writes into every image it exports and the wheelchair reads back (``metadata`` of the
#: network description maps strings to strings; these are the agreed keys, any others are notes for people):
#: the env id the actor was trained on (a Gymnasium id, or ``kenv``/``denv``: ``envs.resolve_env_id``)
IMAGE_METADATA_ENV = "env"
#: the training algorithm (``hsac``, ``ssac``)
IMAGE_METADATA_ALGO = "algo"
#: the run folder's name the actor came from
IMAGE_METADATA_RUN = "run"
#: a fine-tuned image's device and the fitted patient's kind
IMAGE_METADATA_DEVICE = "device"
IMAGE_METADATA_PATIENT = "patient"

HEADER_STRUCT = struct.Struct("<IHHIIBBHIII")
HEADER_SIZE: int = HEADER_STRUCT.size
FLAG_INT8: int = 1 << 0
FLAG_PER_CHANNEL: int = 1 << 1
KNOWN_FLAGS: int = FLAG_INT8 | FLAG_PER_CHANNEL
TLV_INFO_MAGIC: int = 0x6907
TLV_INFO = struct.Struct("<HH")
TLV_ENTRY = struct.Struct("<HH")
TLV_SHA256: int = 0x0010
TLV_PUBKEY: int = 0x0002
TLV_ED25519: int = 0x0024
TRAILER_LAYOUT: tuple[tuple[int, int, str], ...] = (
    (TLV_SHA256, 32, "SHA256"),
    (TLV_PUBKEY, PUBLIC_KEY_SIZE, "PUBKEY"),
    (TLV_ED25519, SIGNATURE_SIZE, "ED25519"),
)
TRAILER_SIZE: int = TLV_INFO.size + sum(TLV_ENTRY.size + n for _, n, _ in TRAILER_LAYOUT)
SIGNING_DOMAIN: bytes = b"NeuRehab actor image v1\x00"
ALIGN: int = 16
MAX_IMAGE_SIZE: int = 64 * 1024 * 1024
MAX_DESCRIPTION_SIZE: int = 1 * 1024 * 1024
MAX_DIM: int = 1 << 20
#: Most hidden layers an image's description may hold.
MAX_HIDDEN_LAYERS: int = 64
ALLOWED_DTYPES: dict[str, np.dtype[Any]] = {"<f4": np.dtype("<f4"), "<i1": np.dtype("<i1"), "<i4": np.dtype("<i4")}


@dataclass(frozen=True, order=True)
class ImageVersion:
    """MCUboot-style image version: major.minor.revision+build."""

    major: int = 0
    minor: int = 0
    revision: int = 0
    build: int = 0

    def __post_init__(self) -> None:
        for name, limit in (("major", 0xFF), ("minor", 0xFF), ("revision", 0xFFFF), ("build", 0xFFFFFFFF)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= limit:
                raise ValueError(f"image version {name} must be an integer in [0, {limit}], got {v!r}")

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.revision}+{self.build}"

    @classmethod
    def parse(cls, text: str) -> ImageVersion:
        """Parse ``"1.2.3+4"`` (revision and build optional)."""
        main, _, build = text.partition("+")
        parts = [int(p) for p in main.split(".")]
        if not 1 <= len(parts) <= 3:
            raise ValueError(f"image version {text!r} is not major[.minor[.revision]][+build]")
        parts += [0] * (3 - len(parts))
        return cls(parts[0], parts[1], parts[2], int(build) if build else 0)


@dataclass(frozen=True)
class ImageHeader:
    """The decoded 32-byte header."""

    format_version: int
    header_size: int
    payload_size: int
    flags: int
    version: ImageVersion
    trailer_size: int

    @property
    def quant(self) -> Quantisation:
        return Quantisation.INT8 if self.flags & FLAG_INT8 else Quantisation.FLOAT32

    @property
    def per_channel(self) -> bool:
        return bool(self.flags & FLAG_PER_CHANNEL)


@dataclass(frozen=True, eq=False)
class LoadedImage:
    """A verified image: header, identity, signer, and the network (float or int8) ready for the emulator.

    ``sha256`` is the image's one identity: the SHA-256 of the whole file, as the dock stores, offers and lists
    it, the wheelchair reports it and summaries and reports name it. ``payload_sha256`` is the trailer's digest
    (header + payload), the value the signature covers; it is not an identity (two signatures of one payload
    share it)."""

    header: ImageHeader
    sha256: bytes
    public_key: bytes
    network: SpikingActorSpec | QuantisedNetwork
    description: dict[str, Any]
    size: int
    payload_sha256: bytes = b""

    @property
    def quant(self) -> Quantisation:
        return Quantisation.INT8 if isinstance(self.network, QuantisedNetwork) else Quantisation.FLOAT32

    @property
    def key_id(self) -> str:
        return key_id_hex(self.public_key)

    @property
    def shape(self) -> NetworkShape:
        return network_shape(self.network)


def network_shape(net: SpikingActorSpec | QuantisedNetwork) -> NetworkShape:
    """The sizes a chip profile checks and costs."""
    quant = Quantisation.INT8 if isinstance(net, QuantisedNetwork) else Quantisation.FLOAT32
    return NetworkShape(obs_dim=net.obs_dim, act_dim=net.act_dim, hidden=tuple(net.hidden), T=net.T, quant=quant,
                        readout=net.readout, early_exit=net.early_exit is not None)


# ============================================================================================ building
def _align(n: int) -> int:
    return (n + ALIGN - 1) // ALIGN * ALIGN


def _arrays_of(net: SpikingActorSpec | QuantisedNetwork) -> list[tuple[str, np.ndarray]]:
    arrays: list[tuple[str, np.ndarray]] = []
    if isinstance(net, QuantisedNetwork):
        for i, q in enumerate(net.layers):
            arrays += [
                (f"layer{i}.weight", q.weight_q),
                (f"layer{i}.weight_scale", q.weight_scale),
                (f"layer{i}.bias_q", q.bias_q),
                (f"layer{i}.threshold_q", q.threshold_q),
            ]
        for name, d in (("mean", net.mean), ("log_std", net.log_std)):
            arrays += [(f"{name}.weight", d.weight_q), (f"{name}.weight_scale", d.weight_scale), (f"{name}.bias", d.bias)]
    else:
        for i, layer in enumerate(net.layers):
            arrays += [(f"layer{i}.weight", layer.weight), (f"layer{i}.bias", layer.bias)]
        arrays += [
            ("mean.weight", net.mean_weight),
            ("mean.bias", net.mean_bias),
            ("log_std.weight", net.log_std_weight),
            ("log_std.bias", net.log_std_bias),
        ]
    arrays += [
        ("action_scale", net.action_scale),
        ("action_bias", net.action_bias),
        ("obs_offset", net.obs_offset),
        ("obs_scale", net.obs_scale),
    ]
    return arrays


def describe(net: SpikingActorSpec | QuantisedNetwork) -> dict[str, Any]:
    """The JSON network description of ``net`` (without the ``arrays`` table)."""
    if isinstance(net, QuantisedNetwork):
        layers = [
            {"beta": b, "threshold": t, "beta_q": q.beta_q, "frac_bits": q.frac_bits, "may_saturate": q.may_saturate}
            for b, t, q in zip(net.betas, net.thresholds, net.layers)
        ]
        quant, per_channel, input_exp = Quantisation.INT8, net.per_channel, net.input_exp
    else:
        layers = [{"beta": layer.beta, "threshold": layer.threshold} for layer in net.layers]
        quant, per_channel, input_exp = Quantisation.FLOAT32, False, None
    return {
        **net.header_json(),
        "quant": quant.value,
        "per_channel": per_channel,
        "input_exp": input_exp,
        "layers": layers,
        "metadata": dict(net.metadata),
    }


def pack_image(
    description: dict[str, Any],
    arrays: Sequence[tuple[str, np.ndarray]],
    signing_key: SigningKey,
    *,
    flags: int,
    version: ImageVersion = ImageVersion(),
    format_version: int | None = None,
) -> bytes:
    """Low-level packing: header, payload (description + arrays at aligned offsets), signed trailer.

    ``format_version`` None: 3 with a ``readout`` key in the description, else 2 with an ``early_exit`` key, else 1.
    Performs no semantic checks (tests use it to make well-signed but malformed images); use :func:`build_image`.
    """
    if format_version is None:
        format_version = READOUT_FORMAT if "readout" in description else EARLY_EXIT_FORMAT if "early_exit" in description else 1
    table = []
    blob = bytearray()
    for name, arr in arrays:
        a = np.ascontiguousarray(arr)
        dtype = a.dtype.newbyteorder("<") if a.dtype.byteorder not in "|<" else a.dtype
        a = a.astype(dtype, copy=False)
        blob += b"\x00" * (_align(len(blob)) - len(blob))
        code = f"<{dtype.kind}{dtype.itemsize}" if dtype.kind in "fiu" else dtype.str
        table.append({"name": name, "dtype": code, "shape": list(a.shape), "offset": len(blob)})
        blob += a.tobytes(order="C")
    desc = dict(description)
    desc["arrays"] = table
    text = json.dumps(desc, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")
    head = struct.pack("<I", len(text)) + text
    payload = head + b"\x00" * (_align(len(head)) - len(head)) + bytes(blob)
    header = HEADER_STRUCT.pack(
        MAGIC, format_version, HEADER_SIZE, len(payload), flags,
        version.major, version.minor, version.revision, version.build, TRAILER_SIZE, 0,
    )  # fmt: skip
    digest = hashlib.sha256(header + payload).digest()
    signature = bytes(signing_key.sign(SIGNING_DOMAIN + digest))
    try:
        Ed25519PublicKey.from_public_bytes(signing_key.public_key).verify(signature, SIGNING_DOMAIN + digest)
    except (InvalidSignature, ValueError):
        raise BadSignature("the signer's signature does not verify with the signing key's public key") from None
    trailer = TLV_INFO.pack(TLV_INFO_MAGIC, TRAILER_SIZE)
    for (tag, _, _), value in zip(TRAILER_LAYOUT, (digest, signing_key.public_key, signature)):
        trailer += TLV_ENTRY.pack(tag, len(value)) + value
    return header + payload + trailer


def build_image(
    network: SpikingActorSpec | QuantisedNetwork,
    quant: Quantisation,
    signing_key: SigningKey,
    *,
    version: ImageVersion = ImageVersion(),
    per_channel: bool = False,
    input_range: float | None = None,
    calibration: npt.ArrayLike | None = None,
) -> bytes:
    """Pack and sign an actor image — the pure function behind ``neurehab export``.

    ``network`` is a float :class:`SpikingActorSpec` (quantised here when ``quant`` is INT8, with
    ``per_channel``, ``input_range`` / ``calibration`` as in :func:`~neuromorphic_coproc.quant.quantise`)
    or an already quantised :class:`QuantisedNetwork` (then ``quant`` must be INT8). ``signing_key`` holds
    the dock's raw public key and a signing function (see :class:`~neuromorphic_coproc.keys.SigningKey`:
    ``SigningKey.from_file("KEY")``); the signature is verified against the public key before returning.
    Set the neuron kind and cut-off on the spec first (``spec.replace(neuron=NeuronKind.SLEAKY, tau=6)``).
    """
    if isinstance(network, QuantisedNetwork):
        if quant is not Quantisation.INT8:
            raise ValueError("a QuantisedNetwork can only be exported as an int8 image")
        net: SpikingActorSpec | QuantisedNetwork = network
    elif quant is Quantisation.INT8:
        net = quantise(network, per_channel=per_channel, input_range=input_range, calibration=calibration)
    elif quant is Quantisation.FLOAT32:
        net = network
    else:  # pragma: no cover - exhaustive enum
        raise ValueError(f"unknown quantisation {quant!r}")
    flags = 0
    if isinstance(net, QuantisedNetwork):
        flags |= FLAG_INT8 | (FLAG_PER_CHANNEL if net.per_channel else 0)
    data = pack_image(describe(net), _arrays_of(net), signing_key, flags=flags, version=version,
                      format_version=format_for(net))
    try:  # what the builder signs, a device loads: read it back with the device's own checks (one set of limits)
        load_image(data, [signing_key.public_key])
    except ImageError as exc:
        raise SpecError(f"the network does not fit the image format, so no device would load it: {exc}") from None
    return data


def format_for(net: SpikingActorSpec | QuantisedNetwork) -> int:
    """The lowest format version that holds ``net``: 3 with ``Readout.RATE``, else 2 with an early exit, else 1."""
    return READOUT_FORMAT if net.readout is not Readout.LAST else EARLY_EXIT_FORMAT if net.early_exit is not None else 1


# ============================================================================================= loading
def read_header(data: bytes) -> ImageHeader:
    """Decode and check the header: size ≥ 32, magic, format version, header fields, total size."""
    if len(data) > MAX_IMAGE_SIZE:
        raise SizeMismatch(f"image is {len(data)} bytes; the largest accepted is {MAX_IMAGE_SIZE}")
    if len(data) < HEADER_SIZE:
        raise SizeMismatch(f"truncated: {len(data)} bytes, but the header alone is {HEADER_SIZE}")
    magic, fmt, hsize, psize, flags, v_maj, v_min, v_rev, v_build, tsize, reserved = HEADER_STRUCT.unpack_from(data)
    if magic != MAGIC:
        raise BadMagic(f"magic is 0x{magic:08X}, expected 0x{MAGIC:08X} (b'NRCI'); this is not an actor image")
    if fmt not in SUPPORTED_VERSIONS:
        raise UnsupportedVersion(f"format version {fmt}; this device reads {', '.join(map(str, SUPPORTED_VERSIONS))}")
    if hsize != HEADER_SIZE:
        raise BadHeader(f"header_size is {hsize}, format version {fmt} has {HEADER_SIZE}")
    if flags & ~KNOWN_FLAGS:
        raise BadHeader(f"unknown flag bits 0x{flags & ~KNOWN_FLAGS:08X}")
    if reserved:
        raise BadHeader(f"reserved field is 0x{reserved:08X}, must be 0")
    if tsize != TRAILER_SIZE:
        raise BadHeader(f"trailer_size is {tsize}, format version {fmt} has {TRAILER_SIZE}")
    expected = HEADER_SIZE + psize + tsize
    if len(data) < expected:
        raise SizeMismatch(f"truncated: {len(data)} bytes, header declares {expected} ({psize}-byte payload)")
    if len(data) > expected:
        raise SizeMismatch(f"oversized: {len(data)} bytes, header declares {expected} ({len(data) - expected} extra)")
    return ImageHeader(fmt, hsize, psize, flags, ImageVersion(v_maj, v_min, v_rev, v_build), tsize)


def read_trailer(data: bytes, header: ImageHeader) -> tuple[bytes, bytes, bytes]:
    """Parse the TLV trailer into (sha256, public key, signature)."""
    off = HEADER_SIZE + header.payload_size
    magic, total = TLV_INFO.unpack_from(data, off)
    if magic != TLV_INFO_MAGIC:
        raise BadTrailer(f"TLV info magic is 0x{magic:04X}, expected 0x{TLV_INFO_MAGIC:04X}")
    if total != header.trailer_size:
        raise BadTrailer(f"TLV area says {total} bytes, header says {header.trailer_size}")
    off += TLV_INFO.size
    values = []
    for tag, length, name in TRAILER_LAYOUT:
        t, n = TLV_ENTRY.unpack_from(data, off)
        if t != tag:
            raise BadTrailer(f"entry {len(values)} has type 0x{t:04X}, expected {name} (0x{tag:04X})")
        if n != length:
            raise BadTrailer(f"{name} entry is {n} bytes, expected {length}")
        off += TLV_ENTRY.size
        values.append(bytes(data[off : off + n]))
        off += n
    return values[0], values[1], values[2]


def verify_image(data: bytes, trusted_keys: Iterable[bytes] | None) -> tuple[ImageHeader, bytes, bytes]:
    """Structure, hash, trust and signature checks. ``trusted_keys=None`` trusts the image's own key
    (inspection only). Returns (header, sha256, public key)."""
    data = bytes(data)
    header = read_header(data)
    digest, public_key, signature = read_trailer(data, header)
    actual = hashlib.sha256(data[: HEADER_SIZE + header.payload_size]).digest()
    if actual != digest:
        raise HashMismatch(f"SHA-256 of header + payload is {actual.hex()[:16]}…, trailer says {digest.hex()[:16]}…")
    if trusted_keys is not None:
        trusted = {bytes(k) for k in trusted_keys}
        if not trusted:
            raise UntrustedKey("no trusted keys are configured on this device")
        if public_key not in trusted:
            ids = ", ".join(sorted(key_id_hex(k) for k in trusted if len(k) == PUBLIC_KEY_SIZE))
            raise UntrustedKey(f"signed by key {key_id_hex(public_key)}, which is not trusted (trusted: {ids})")
    try:
        Ed25519PublicKey.from_public_bytes(public_key).verify(signature, SIGNING_DOMAIN + digest)
    except (InvalidSignature, ValueError):
        raise BadSignature(f"Ed25519 signature does not verify with key {key_id_hex(public_key)}") from None
    return header, digest, public_key


# --------------------------------------------------------------------------- payload parsing (strict)
def _json_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} in description")


def _req_int(d: dict[str, Any], key: str, lo: int, hi: int, where: str = "") -> int:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise MalformedPayload(f"{where}{key} must be an integer in [{lo}, {hi}], got {shown(v, 60)}")
    return v


def _req_float(d: dict[str, Any], key: str, where: str = "") -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MalformedPayload(f"{where}{key} must be a finite number, got {v!r}")
    return float(v)


def _exact(d: Any, keys: set[str], where: str, optional: frozenset[str] = frozenset()) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise MalformedPayload(f"{where} must be a JSON object")
    unknown, missing = set(d) - keys - optional, keys - set(d)
    if unknown:
        raise MalformedPayload(f"{where} has unknown key(s) {sorted(unknown)}")
    if missing:
        raise MalformedPayload(f"{where} lacks key(s) {sorted(missing)}")
    return d


_DESC_KEYS_V1 = set(HEADER_FIELDS) - {"early_exit", "readout"} | {"quant", "per_channel", "input_exp", "layers", "arrays", "metadata"}
_FORMAT_KEYS: dict[int, tuple[set[str], frozenset[str]]] = {  # keys beyond format 1's: (required, optional)
    1: (set(), frozenset()), 2: ({"early_exit"}, frozenset()), 3: (set(), frozenset({"early_exit", "readout"}))}


def _description_keys(desc: Any, fmt: int) -> dict[str, Any]:
    """The description's key set in format ``fmt`` (module docstring), its early exit and its readout."""
    if fmt < READOUT_FORMAT and isinstance(desc, dict) and "readout" in desc:
        raise MalformedPayload(f"description has a readout, which format {fmt} does not hold (format {READOUT_FORMAT} does)")
    required, optional = _FORMAT_KEYS[fmt]
    desc = _exact(desc, _DESC_KEYS_V1 | required, "description", optional)
    _early_exit_entry(desc.get("early_exit"))
    readout = desc.get("readout", Readout.LAST.value)
    if not isinstance(readout, str) or readout not in {r.value for r in Readout}:
        raise MalformedPayload(f"readout must be one of {', '.join(repr(r.value) for r in Readout)}, got {readout!r}")
    return desc


def _early_exit_entry(value: Any) -> None:
    """Check a format-2 description's ``early_exit``: null, or exactly {eps: number in [0, 2], m: int ≥ 1}."""
    if value is None:
        return
    _exact(value, {"eps", "m"}, "early_exit")
    eps = _req_float(value, "eps", "early_exit.")
    if not 0.0 <= eps <= EXIT_EPS_MAX:
        raise MalformedPayload(f"early_exit.eps must be in [0, {EXIT_EPS_MAX}], got {eps!r}")
    _req_int(value, "m", 1, EXIT_M_MAX, "early_exit.")
_LAYER_KEYS_F32 = {"beta", "threshold"}
_LAYER_KEYS_INT8 = {"beta", "threshold", "beta_q", "frac_bits", "may_saturate"}


def _expected_arrays(desc: dict[str, Any], quant: Quantisation) -> dict[str, tuple[str, tuple[int, ...]]]:
    obs, act, hidden = desc["obs_dim"], desc["act_dim"], desc["hidden"]
    exp: dict[str, tuple[str, tuple[int, ...]]] = {}
    fan_in = obs
    for i, h in enumerate(hidden):
        if quant is Quantisation.INT8:
            exp[f"layer{i}.weight"] = ("<i1", (h, fan_in))
            exp[f"layer{i}.weight_scale"] = ("<f4", (h,))
            exp[f"layer{i}.bias_q"] = ("<i4", (h,))
            exp[f"layer{i}.threshold_q"] = ("<i4", (h,))
        else:
            exp[f"layer{i}.weight"] = ("<f4", (h, fan_in))
            exp[f"layer{i}.bias"] = ("<f4", (h,))
        fan_in = h
    for name in ("mean", "log_std"):
        exp[f"{name}.weight"] = ("<i1" if quant is Quantisation.INT8 else "<f4", (act, fan_in))
        if quant is Quantisation.INT8:
            exp[f"{name}.weight_scale"] = ("<f4", (act,))
        exp[f"{name}.bias"] = ("<f4", (act,))
    for name, n in (("action_scale", act), ("action_bias", act), ("obs_offset", obs), ("obs_scale", obs)):
        exp[name] = ("<f4", (n,))
    return exp


def parse_payload(payload: bytes, header: ImageHeader) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Parse the description and arrays of an authenticated payload, checking layout and shapes."""
    if len(payload) < 4:
        raise MalformedPayload(f"payload is {len(payload)} bytes, too short for its description length")
    (dlen,) = struct.unpack_from("<I", payload)
    if dlen > MAX_DESCRIPTION_SIZE or 4 + dlen > len(payload):
        raise MalformedPayload(f"description length {dlen} exceeds the payload ({len(payload)} bytes)")
    try:
        desc = json.loads(payload[4 : 4 + dlen].decode("utf-8"), parse_constant=_json_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise MalformedPayload(f"description is not valid JSON: {exc}") from None
    desc = _description_keys(desc, header.format_version)
    blob_start = _align(4 + dlen)
    if blob_start > len(payload) or any(payload[4 + dlen : blob_start]):
        raise MalformedPayload("padding after the description is missing or not zero")
    try:
        quant = Quantisation(desc["quant"])
        NeuronKind(desc["neuron"])
    except (ValueError, TypeError):
        raise MalformedPayload(f"quant {desc.get('quant')!r} or neuron {desc.get('neuron')!r} unknown") from None
    if quant is not header.quant:
        raise MalformedPayload(f"description says {quant.value} but the header flags say {header.quant.value}")
    if not isinstance(desc["per_channel"], bool) or desc["per_channel"] != header.per_channel:
        raise MalformedPayload("per_channel disagrees with the header flags")
    if quant is Quantisation.FLOAT32 and desc["per_channel"]:
        raise MalformedPayload("per_channel is only meaningful for int8 images")
    _req_int(desc, "obs_dim", 1, MAX_DIM)
    _req_int(desc, "act_dim", 1, MAX_DIM)
    T = _req_int(desc, "T", 1, 1 << 16)
    _req_int(desc, "tau", 1, T)
    hidden = desc["hidden"]
    if not isinstance(hidden, list) or not 1 <= len(hidden) <= MAX_HIDDEN_LAYERS:
        raise MalformedPayload(f"hidden must be a list of 1..{MAX_HIDDEN_LAYERS} sizes, got {hidden!r}")
    for i in range(len(hidden)):
        _req_int({"h": hidden[i]}, "h", 1, MAX_DIM, where=f"hidden[{i}] ")
    if quant is Quantisation.INT8:
        _req_int(desc, "input_exp", -32, 32)
    elif desc["input_exp"] is not None:
        raise MalformedPayload("input_exp must be null for a float32 image")
    layers = desc["layers"]
    if not isinstance(layers, list) or len(layers) != len(hidden):
        raise ShapeMismatch(f"{len(layers) if isinstance(layers, list) else '?'} layer entries for {len(hidden)} hidden sizes")
    for i, layer in enumerate(layers):
        where = f"layers[{i}]"
        _exact(layer, _LAYER_KEYS_INT8 if quant is Quantisation.INT8 else _LAYER_KEYS_F32, where)
        _req_float(layer, "beta", where + ".")
        _req_float(layer, "threshold", where + ".")
        if quant is Quantisation.INT8:
            _req_int(layer, "beta_q", 0, BETA_ONE, where + ".")
            _req_int(layer, "frac_bits", 0, MAX_FRAC_BITS, where + ".")
            if not isinstance(layer["may_saturate"], bool):
                raise MalformedPayload(f"{where}.may_saturate must be a boolean")
    meta = desc["metadata"]
    if not isinstance(meta, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise MalformedPayload("metadata must map strings to strings")

    table = desc["arrays"]
    if not isinstance(table, list):
        raise MalformedPayload("arrays must be a list")
    expected = _expected_arrays(desc, quant)
    blob = memoryview(payload)[blob_start:]
    arrays: dict[str, np.ndarray] = {}
    cursor = 0
    for j, entry in enumerate(table):
        _exact(entry, {"name", "dtype", "shape", "offset"}, f"arrays[{j}]")
        name, dt, shape, offset = entry["name"], entry["dtype"], entry["shape"], entry["offset"]
        if not isinstance(name, str) or name in arrays:
            raise MalformedPayload(f"arrays[{j}] has a bad or duplicate name {name!r}")
        if name not in expected:
            raise MalformedPayload(f"unexpected array {name!r}")
        if dt not in ALLOWED_DTYPES:
            raise MalformedPayload(f"array {name} has dtype {dt!r}; allowed: {sorted(ALLOWED_DTYPES)}")
        if not isinstance(shape, list) or not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_DIM for n in shape):
            raise MalformedPayload(f"array {name} has a bad shape {shape!r}")
        exp_dt, exp_shape = expected[name]
        if dt != exp_dt:
            raise MalformedPayload(f"array {name} has dtype {dt}, expected {exp_dt}")
        if tuple(shape) != exp_shape:
            raise ShapeMismatch(f"array {name} has shape {tuple(shape)}, the description implies {exp_shape}")
        if isinstance(offset, bool) or not isinstance(offset, int) or offset != _align(cursor):
            raise MalformedPayload(f"array {name} at offset {offset!r}, expected {_align(cursor)} (canonical layout)")
        if any(blob[cursor:offset]):
            raise MalformedPayload(f"padding before array {name} is not zero")
        dtype = ALLOWED_DTYPES[dt]
        nbytes = int(np.prod(exp_shape, dtype=np.int64)) * dtype.itemsize
        if offset + nbytes > len(blob):
            raise MalformedPayload(f"array {name} ({nbytes} bytes at {offset}) runs past the payload end")
        arrays[name] = np.frombuffer(blob[offset : offset + nbytes], dtype=dtype).reshape(exp_shape).copy()
        cursor = offset + nbytes
    missing = set(expected) - set(arrays)
    if missing:
        raise MalformedPayload(f"missing array(s) {sorted(missing)}")
    if cursor != len(blob):
        raise MalformedPayload(f"{len(blob) - cursor} unexplained bytes after the last array")
    return desc, arrays


def _network_from(desc: dict[str, Any], arrays: dict[str, np.ndarray]) -> SpikingActorSpec | QuantisedNetwork:
    quant = Quantisation(desc["quant"])
    common = dict(
        **ActorHeader.header_from_json(desc),
        action_scale=arrays["action_scale"],
        action_bias=arrays["action_bias"],
        obs_offset=arrays["obs_offset"],
        obs_scale=arrays["obs_scale"],
        metadata=dict(desc["metadata"]),
    )
    for name in ("action_scale", "action_bias", "obs_offset", "obs_scale"):
        if not np.all(np.isfinite(arrays[name])):
            raise MalformedPayload(f"array {name} has NaN or infinite entries")
    try:
        if quant is Quantisation.FLOAT32:
            layers = tuple(
                HiddenLayer(arrays[f"layer{i}.weight"], arrays[f"layer{i}.bias"], d["beta"], d["threshold"])
                for i, d in enumerate(desc["layers"])
            )
            return SpikingActorSpec(
                layers=layers,
                mean_weight=arrays["mean.weight"],
                mean_bias=arrays["mean.bias"],
                log_std_weight=arrays["log_std.weight"],
                log_std_bias=arrays["log_std.bias"],
                **common,
            )
        qlayers = tuple(
            QuantisedLayer(
                weight_q=arrays[f"layer{i}.weight"],
                weight_scale=arrays[f"layer{i}.weight_scale"],
                frac_bits=d["frac_bits"],
                bias_q=arrays[f"layer{i}.bias_q"],
                threshold_q=arrays[f"layer{i}.threshold_q"],
                beta_q=d["beta_q"],
                may_saturate=d["may_saturate"],
            )
            for i, d in enumerate(desc["layers"])
        )
        decoders = {
            n: QuantisedDecoder(arrays[f"{n}.weight"], arrays[f"{n}.weight_scale"], arrays[f"{n}.bias"])
            for n in ("mean", "log_std")
        }
        return QuantisedNetwork(
            input_exp=desc["input_exp"],
            per_channel=desc["per_channel"],
            layers=qlayers,
            mean=decoders["mean"],
            log_std=decoders["log_std"],
            betas=tuple(float(d["beta"]) for d in desc["layers"]),
            thresholds=tuple(float(d["threshold"]) for d in desc["layers"]),
            **common,
        )
    except SpecError as exc:
        raise MalformedPayload(str(exc)) from None


def load_image(
    data: bytes,
    trusted_keys: Sequence[bytes] | None,
    profile: ChipProfile | None = None,
) -> LoadedImage:
    """Verify and decode an image; refuse it with the named :class:`ImageError` on the first failed check.

    ``trusted_keys`` are raw 32-byte Ed25519 public keys (see :mod:`neuromorphic_coproc.keys`); ``None``
    skips the trust check but still verifies the signature with the image's own key (for inspection and
    explicitly insecure development runs only). With a ``profile`` the network must also fit its limits.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise SizeMismatch(f"an image is bytes, got {type(data).__name__}")
    data = bytes(data)
    header, digest, public_key = verify_image(data, trusted_keys)
    payload = data[HEADER_SIZE : HEADER_SIZE + header.payload_size]
    try:
        desc, arrays = parse_payload(payload, header)
        network = _network_from(desc, arrays)
    except ImageError:
        raise
    except Exception as exc:  # noqa: BLE001 - any parser surprise is a malformed payload, never a crash
        raise MalformedPayload(f"{type(exc).__name__}: {exc}") from None
    if profile is not None:
        profile.check(network_shape(network))
    desc = {k: v for k, v in desc.items() if k != "arrays"}
    return LoadedImage(header=header, sha256=hashlib.sha256(data).digest(), public_key=public_key, network=network,
                       description=desc, size=len(data), payload_sha256=digest)
