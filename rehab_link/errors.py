"""The exceptions of the dock link. Everything the package raises on purpose derives from :class:`LinkError`.

Each message is one line naming the bad value (a peer's or signer's text in it through :func:`escape_controls`). Both peers map an error to an :class:`~rehab_link.messages.ErrorCode`
when they tell the other side why they are closing (:attr:`LinkError.code`).
"""

from __future__ import annotations


def escape_controls(text: str) -> str:
    """``text`` with each character that is not printable as its escape (a newline as ``\\n``): one line that
    cannot forge a line of a log or a record, whatever a peer or a signer wrote."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class LinkError(Exception):
    """Base class of every error the link raises on purpose."""

    code = "protocol"


class FrameError(LinkError):
    """Bytes on the wire that are not a valid frame (magic, version, type, flags, length, checksum)."""

    code = "bad-frame"


class FrameTooLarge(FrameError):
    """A frame header announces a payload longer than :data:`rehab_link.frame.MAX_PAYLOAD`."""

    code = "too-large"


class ChecksumError(FrameError):
    """The CRC-32 of a frame does not match its header and payload."""


class MessageError(LinkError):
    """A well-framed payload that is not a valid message of its type (JSON, keys, value types, ranges)."""

    code = "bad-message"


class SequenceError(LinkError):
    """A frame's sequence number is not the next one expected on this connection."""

    code = "bad-sequence"


class UnexpectedMessage(LinkError):
    """A valid message that the protocol does not allow at this point of the conversation."""

    code = "unexpected"


class AuthError(LinkError):
    """Authentication failed: unknown device, wrong key, replayed nonce, or a dock that could not prove itself."""

    code = "auth-failed"


class IntegrityError(LinkError):
    """A frame after the handshake that is not sealed by the peer's session key (forged, altered, replayed,
    reordered or sent in clear), or a frame sealed where the handshake was not finished."""

    code = "integrity"


class LinkTimeout(LinkError):
    """The peer sent nothing (not even a keep-alive) within the timeout, or a deadline passed."""

    code = "timeout"


class LinkClosed(LinkError):
    """The connection closed (possibly in the middle of a frame)."""

    code = "closed"


class RemoteError(LinkError):
    """The peer sent an ERROR message: ``remote_code`` is its code, the message its text."""

    def __init__(self, remote_code: str, message: str) -> None:
        # The peer's text is shown on one line: its control characters escaped, so it cannot forge log lines.
        super().__init__(f"peer refused: {escape_controls(message)} ({remote_code})")
        self.remote_code = remote_code
        self.remote_message = message


class IdentityError(LinkError):
    """A device identity file (device id and secret) is missing or malformed."""

    code = "identity"
