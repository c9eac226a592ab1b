"""The signed actor image: round trips, every refusal naming its check, keys, and a parser fuzz test."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from neuromorphic_coproc import (
    BadHeader,
    BadMagic,
    BadSignature,
    BadTrailer,
    HashMismatch,
    ImageError,
    ImageVersion,
    KeyFormatError,
    MalformedPayload,
    NeuronKind,
    ProfileLimitExceeded,
    QuantisedNetwork,
    Quantisation,
    ShapeMismatch,
    SigningKey,
    SizeMismatch,
    SpikingActorSpec,
    UnsupportedVersion,
    UntrustedKey,
    build_image,
    generate_keypair,
    load_image,
    load_profile,
    load_public_key,
    save_keypair,
)
from neuromorphic_coproc.image import (
    FLAG_INT8,
    HEADER_SIZE,
    SIGNING_DOMAIN,
    _arrays_of,
    describe,
    pack_image,
)
from neuromorphic_coproc.keys import public_key_pem

KEY = SigningKey.generate()
OTHER = SigningKey.generate()
SPEC = SpikingActorSpec.random(3, 2, (12, 10, 8), seed=1, neuron=NeuronKind.SLEAKY, tau=5, action_scale=(2.0, 1.0))
SPEC = SPEC.replace(metadata={"run": "unit-test"})
IMAGES = {q: build_image(SPEC, q, KEY, version=ImageVersion(1, 2, 3, 4)) for q in Quantisation}
INT8 = IMAGES[Quantisation.INT8]


def _load(data: bytes, keys: list[bytes] | None = None, profile: object = None) -> object:
    return load_image(data, [KEY.public_key] if keys is None else keys, profile)  # type: ignore[arg-type]


def _resign(data: bytes, key: SigningKey = KEY) -> bytes:
    """Recompute hash and signature after tampering with header or payload (a well-signed bad image)."""
    (psize,) = struct.unpack_from("<I", data, 8)
    body = data[: HEADER_SIZE + psize]
    digest = hashlib.sha256(body).digest()
    sig = key.sign(SIGNING_DOMAIN + digest)
    trailer = bytearray(data[HEADER_SIZE + psize :])
    trailer[8:40] = digest
    trailer[44:76] = key.public_key
    trailer[80:144] = sig
    return body + bytes(trailer)


# ------------------------------------------------------------------------------------------ round trip
def test_float32_round_trip_is_exact() -> None:
    img = _load(IMAGES[Quantisation.FLOAT32])
    net = img.network
    assert isinstance(net, SpikingActorSpec) and img.quant is Quantisation.FLOAT32
    assert img.header.version == ImageVersion(1, 2, 3, 4) and str(img.header.version) == "1.2.3+4"
    assert net.neuron is NeuronKind.SLEAKY and (net.T, net.tau) == (16, 5) and net.metadata == {"run": "unit-test"}
    for a, b in zip(net.layers, SPEC.layers):
        np.testing.assert_array_equal(a.weight, b.weight)
        np.testing.assert_array_equal(a.bias, b.bias)
        assert (a.beta, a.threshold) == (b.beta, b.threshold)
    for name in ("mean_weight", "mean_bias", "log_std_weight", "log_std_bias", "action_scale", "action_bias", "obs_offset", "obs_scale"):
        np.testing.assert_array_equal(getattr(net, name), getattr(SPEC, name))
    data = IMAGES[Quantisation.FLOAT32]
    assert img.payload_sha256 == hashlib.sha256(data[: HEADER_SIZE + img.header.payload_size]).digest()
    assert img.sha256 == hashlib.sha256(data).digest()  # the identity: the whole file, as the dock keys it


def test_int8_round_trip_is_exact() -> None:
    from neuromorphic_coproc import quantise

    for per_channel in (False, True):
        expected = quantise(SPEC, per_channel=per_channel)
        img = _load(build_image(SPEC, Quantisation.INT8, KEY, per_channel=per_channel), profile=load_profile("loihi"))
        net = img.network
        assert isinstance(net, QuantisedNetwork) and net.per_channel is per_channel
        assert img.header.per_channel is per_channel
        assert net.input_exp == expected.input_exp
        for a, b in zip(net.layers, expected.layers):
            for f in ("weight_q", "weight_scale", "bias_q", "threshold_q"):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            assert (a.beta_q, a.frac_bits, a.may_saturate) == (b.beta_q, b.frac_bits, b.may_saturate)
        np.testing.assert_array_equal(net.mean.weight_q, expected.mean.weight_q)
        # a quantised network can be exported as is
        assert build_image(expected, Quantisation.INT8, KEY) == build_image(SPEC, Quantisation.INT8, KEY, per_channel=per_channel)


def test_image_is_deterministic_and_has_no_pickle() -> None:
    assert build_image(SPEC, Quantisation.INT8, KEY) == build_image(SPEC, Quantisation.INT8, KEY)
    assert INT8[:4] == b"NRCI"
    (dlen,) = struct.unpack_from("<I", INT8, HEADER_SIZE)
    desc = json.loads(INT8[HEADER_SIZE + 4 : HEADER_SIZE + 4 + dlen])
    assert desc["quant"] == "int8" and desc["hidden"] == [12, 10, 8]
    assert b"\x80\x04\x95" not in INT8 and b"numpy" not in INT8  # no pickle protocol header, no npy


def test_signer_must_match_public_key() -> None:
    liar = SigningKey(public_key=KEY.public_key, sign=OTHER.sign)
    with pytest.raises(BadSignature):
        build_image(SPEC, Quantisation.FLOAT32, liar)


# ------------------------------------------------------------------------------------------- refusals
def _refused(data: bytes, exc: type[ImageError], check: str, **kwargs: object) -> str:
    with pytest.raises(exc) as info:
        _load(data, **kwargs)  # type: ignore[arg-type]
    assert f"{check} check failed" in str(info.value)
    return str(info.value)


def test_truncated_images_are_refused() -> None:
    for n in (0, 10, HEADER_SIZE - 1, HEADER_SIZE, len(INT8) // 2, len(INT8) - 1):
        msg = _refused(INT8[:n], SizeMismatch, "size")
        assert "truncated" in msg


def test_oversized_image_is_refused() -> None:
    assert "oversized" in _refused(INT8 + b"\x00", SizeMismatch, "size")
    assert "oversized" in _refused(INT8 + INT8, SizeMismatch, "size")


def test_bad_magic_and_wrong_version() -> None:
    _refused(b"XXXX" + INT8[4:], BadMagic, "magic")
    wrong = bytearray(INT8)
    wrong[4:6] = struct.pack("<H", 4)  # formats 1, 2 and 3 are read (2: the early exit, 3: the readout)
    assert "format version 4" in _refused(_resign(bytes(wrong)), UnsupportedVersion, "format version")


def test_bad_header_fields() -> None:
    for off, value in ((6, struct.pack("<H", 40)), (12, struct.pack("<I", 1 << 7)), (28, struct.pack("<I", 1)), (24, struct.pack("<I", 12))):
        bad = bytearray(INT8)
        bad[off : off + len(value)] = value
        _refused(_resign(bytes(bad)), BadHeader, "header")


def test_every_single_bit_flip_is_refused() -> None:
    small = build_image(SpikingActorSpec.random(2, 1, (3,), seed=0), Quantisation.INT8, KEY)
    rng = np.random.default_rng(0)
    for pos in range(len(small)):
        bad = bytearray(small)
        bad[pos] ^= 1 << int(rng.integers(8))
        with pytest.raises(ImageError):
            _load(bytes(bad))


def test_bit_flip_in_payload_fails_hash_and_in_signature_fails_signature() -> None:
    bad = bytearray(INT8)
    bad[HEADER_SIZE + 100] ^= 0x10
    _refused(bytes(bad), HashMismatch, "hash")
    bad = bytearray(INT8)
    bad[-5] ^= 0x01
    _refused(bytes(bad), BadSignature, "signature")
    bad = bytearray(INT8)
    bad[-70] ^= 0x01  # PUBKEY TLV value
    _refused(bytes(bad), UntrustedKey, "trusted key")


def test_trailer_damage() -> None:
    psize = struct.unpack_from("<I", INT8, 8)[0]
    t = HEADER_SIZE + psize
    for off, value in ((0, b"\x00\x00"), (2, struct.pack("<H", 1)), (4, struct.pack("<H", 0x24)), (6, struct.pack("<H", 31))):
        bad = bytearray(INT8)
        bad[t + off : t + off + 2] = value
        _refused(bytes(bad), BadTrailer, "trailer")


def test_wrongly_signed_images() -> None:
    foreign = build_image(SPEC, Quantisation.INT8, OTHER)
    msg = _refused(foreign, UntrustedKey, "trusted key")
    assert "not trusted" in msg
    _refused(INT8, UntrustedKey, "trusted key", keys=[])
    # a signature by OTHER presented under the trusted key
    forged = bytearray(foreign)
    forged[-100:-68] = KEY.public_key
    _refused(bytes(forged), BadSignature, "signature")
    assert _load(foreign, keys=[KEY.public_key, OTHER.public_key]).key_id == load_image(foreign, None).key_id


def test_shape_mismatched_image() -> None:
    desc = describe(SPEC)
    arrays = _arrays_of(SPEC)
    arrays[0] = ("layer0.weight", np.zeros((12, 4), np.float32))  # fan-in 4, description says obs_dim 3
    _refused(pack_image(desc, arrays, KEY, flags=0), ShapeMismatch, "shape")
    desc2 = dict(desc, hidden=[12, 10, 9])
    _refused(pack_image(desc2, _arrays_of(SPEC), KEY, flags=0), ShapeMismatch, "shape")
    desc3 = dict(desc, layers=desc["layers"][:2])
    _refused(pack_image(desc3, _arrays_of(SPEC), KEY, flags=0), ShapeMismatch, "shape")


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d, a: (dict(d, extra=1), a), "unknown key"),
        (lambda d, a: ({k: v for k, v in d.items() if k != "tau"}, a), "lacks key"),
        (lambda d, a: (dict(d, neuron="izhikevich"), a), "neuron"),
        (lambda d, a: (dict(d, tau=99), a), "tau"),
        (lambda d, a: (d, a[:-1]), "missing array"),
        (lambda d, a: (d, a + [("bonus", np.zeros(1, np.float32))]), "unexpected array"),
        (lambda d, a: (d, [(n, x.astype(np.float64)) if n == "obs_scale" else (n, x) for n, x in a]), "dtype"),
        (lambda d, a: (d, [(n, np.full_like(x, np.nan)) if n == "layer1.bias" else (n, x) for n, x in a]), "NaN"),
        (lambda d, a: (dict(d, quant="int8"), a), "header flags"),
    ],
)
def test_malformed_payloads(mutate: object, needle: str) -> None:
    desc, arrays = mutate(describe(SPEC), _arrays_of(SPEC))  # type: ignore[operator]
    msg = _refused(pack_image(desc, arrays, KEY, flags=0), MalformedPayload, "payload")
    assert needle in msg


def test_profile_limits() -> None:
    loihi = load_profile("loihi")
    assert "int8" in _refused(IMAGES[Quantisation.FLOAT32], ProfileLimitExceeded, "chip profile", profile=loihi)
    wide = build_image(SpikingActorSpec.random(3, 1, (20000,), seed=0, gain=1.0), Quantisation.INT8, KEY)
    assert "20000 neurons" in _refused(wide, ProfileLimitExceeded, "chip profile", profile=loihi)
    long = build_image(SpikingActorSpec.random(3, 1, (4,), seed=0, T=100), Quantisation.INT8, KEY)
    assert "T = 100" in _refused(long, ProfileLimitExceeded, "chip profile", profile=loihi)
    _load(INT8, profile=loihi)


# ------------------------------------------------------------------------------------------------ keys
def test_key_files(tmp_path: Path) -> None:
    pem, pub = generate_keypair()
    priv_path, pub_path = save_keypair(tmp_path / "dock", pem)
    assert pub_path.name == "dock.pub"
    assert stat.S_IMODE(os.stat(priv_path).st_mode) == 0o600
    assert load_public_key(pub_path) == pub
    with pytest.raises(FileExistsError):
        save_keypair(tmp_path / "dock", pem)
    signer = SigningKey.from_file(priv_path)
    assert signer.public_key == pub
    img = build_image(SPEC, Quantisation.INT8, signer)
    assert load_image(img, [load_public_key(pub_path)], None).key_id == load_image(img, None).key_id
    (tmp_path / "raw").write_bytes(pub)
    (tmp_path / "hex").write_text(pub.hex() + "\n")
    assert load_public_key(tmp_path / "raw") == load_public_key(tmp_path / "hex") == pub
    assert public_key_pem(pub) == pub_path.read_bytes()
    (tmp_path / "junk").write_text("not a key")
    with pytest.raises(KeyFormatError):
        load_public_key(tmp_path / "junk")
    with pytest.raises(KeyFormatError):
        SigningKey.from_file(tmp_path / "junk")


# ------------------------------------------------------------------------------------------------ fuzz
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400))
def test_fuzz_random_bytes_only_raise_image_errors(data: bytes) -> None:
    with pytest.raises(ImageError):
        load_image(data, [KEY.public_key], None)
    with pytest.raises(ImageError):
        load_image(b"NRCI\x01\x00\x20\x00" + data, [KEY.public_key], None)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.tuples(st.integers(0, len(INT8) - 1), st.integers(1, 255)), min_size=1, max_size=4),
    st.integers(0, len(INT8)),
    st.binary(max_size=8),
)
def test_fuzz_mutated_images_are_refused(edits: list[tuple[int, int]], cut: int, tail: bytes) -> None:
    bad = bytearray(INT8)
    for pos, xor in edits:
        bad[pos] ^= xor
    bad = bytes(bad[:cut]) + tail
    if bad == INT8:
        return
    with pytest.raises(ImageError):
        load_image(bad, [KEY.public_key], None)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzz_well_signed_garbage_descriptions(data: st.DataObject) -> None:
    """Authenticated but hostile payloads (a compromised dock key) still only raise ImageError."""
    desc = describe(SPEC)
    key = data.draw(st.sampled_from(sorted(desc)))
    value = data.draw(
        st.one_of(
            st.none(), st.booleans(), st.integers(-(2**40), 2**40), st.floats(allow_nan=False),
            st.text(max_size=5), st.lists(st.integers(-5, 50), max_size=4), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
        )
    )  # fmt: skip
    desc[key] = value
    try:
        img = pack_image(desc, _arrays_of(SPEC), KEY, flags=0)
    except (TypeError, ValueError):
        return  # not even JSON-serialisable
    with contextlib.suppress(ImageError):
        load_image(img, [KEY.public_key], None)


def test_flags_reflect_quantisation() -> None:
    assert struct.unpack_from("<I", INT8, 12)[0] & FLAG_INT8
    assert not struct.unpack_from("<I", IMAGES[Quantisation.FLOAT32], 12)[0] & FLAG_INT8
