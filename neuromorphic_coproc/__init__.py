"""NeuRehab's neuromorphic coprocessor: actor-image format, int8 quantisation, numpy emulator, chip profiles
and the command interface the ARM controller drives. numpy only (plus cryptography for Ed25519 and pyyaml
for profiles); never torch.

Public API (what ``dock`` and ``firmware_sim`` use):

* images: :func:`build_image`, :func:`load_image`, :class:`LoadedImage`, :class:`ImageVersion`,
  :class:`Quantisation`
* keys: :func:`generate_keypair`, :func:`save_keypair`, :func:`load_public_key`, :class:`SigningKey`
* network: :class:`SpikingActorSpec`, :class:`HiddenLayer`, :class:`NeuronKind`, :class:`Readout`,
  :class:`ReferenceActor`
* quantisation: :func:`quantise`, :class:`QuantisedNetwork`, :class:`IntegerReference`
* emulator: :class:`Emulator`, :class:`InferenceResult`, :class:`InferenceCounters`, :class:`Accumulation`
* profiles: :func:`load_profile`, :class:`ChipProfile`
* command interface: :class:`Coprocessor`, :class:`DeviceState`
* timing: :func:`worst_case_latency_us` (the largest modelled latency of an image's inference)
* errors: :mod:`neuromorphic_coproc.errors`
"""

from neuromorphic_coproc.emulator import Accumulation, Emulator, InferenceCounters, InferenceResult
from neuromorphic_coproc.errors import (
    BadHeader,
    BadMagic,
    BadSignature,
    BadTrailer,
    CommandError,
    CoprocError,
    HashMismatch,
    ImageError,
    KeyFormatError,
    MalformedPayload,
    ObservationError,
    ProfileError,
    ProfileLimitExceeded,
    QuantisationError,
    ShapeMismatch,
    SizeMismatch,
    SpecError,
    UnsupportedVersion,
    UntrustedKey,
)
from neuromorphic_coproc.image import ImageVersion, LoadedImage, build_image, load_image
from neuromorphic_coproc.interface import Coprocessor, DeviceState
from neuromorphic_coproc.keys import SigningKey, generate_keypair, load_public_key, save_keypair
from neuromorphic_coproc.network import HiddenLayer, NeuronKind, Readout, ReferenceActor, SpikingActorSpec
from neuromorphic_coproc.profiles import ChipProfile, load_profile
from neuromorphic_coproc.quant import IntegerReference, QuantisedNetwork, Quantisation, quantise
from neuromorphic_coproc.worst_case import worst_case_latency_us

__all__ = [
    "Accumulation",
    "BadHeader",
    "BadMagic",
    "BadSignature",
    "BadTrailer",
    "ChipProfile",
    "CommandError",
    "Coprocessor",
    "CoprocError",
    "DeviceState",
    "Emulator",
    "HashMismatch",
    "HiddenLayer",
    "ImageError",
    "ImageVersion",
    "InferenceCounters",
    "InferenceResult",
    "IntegerReference",
    "KeyFormatError",
    "LoadedImage",
    "MalformedPayload",
    "NeuronKind",
    "ObservationError",
    "ProfileError",
    "ProfileLimitExceeded",
    "QuantisationError",
    "QuantisedNetwork",
    "Quantisation",
    "Readout",
    "ReferenceActor",
    "ShapeMismatch",
    "SigningKey",
    "SizeMismatch",
    "SpecError",
    "SpikingActorSpec",
    "UnsupportedVersion",
    "UntrustedKey",
    "build_image",
    "generate_keypair",
    "load_image",
    "load_profile",
    "load_public_key",
    "quantise",
    "save_keypair",
    "worst_case_latency_us",
]
