"""MAVLink 2 message signing: the shared key, its file, and the checks both ends of the link run.

Frame format (https://mavlink.io/en/guide/message_signing.html): a signed MAVLink 2 frame has
incompat flag 0x01 and 13 more bytes, ``link_id`` (1), ``timestamp`` (6, little endian, 10 us
units since 2015-01-01 00:00:00 UTC, strictly increasing per link) and the first 6 bytes of
``SHA-256(secret_key + header + payload + crc + link_id + timestamp)``.

pymavlink does the framing: a ``MAVLinkSigning`` state on the encoder signs every packed message
(and adds 1 to the timestamp each time), and on the parser rejects a frame whose signature fails
unless ``allow_unsigned_callback`` accepts its id (robust parsing then returns it as
``MAVLink_bad_data`` with reason :data:`REJECTED_REASON`). Two things are ours:

* :class:`SignatureVerifier` replaces the parser's ``check_signature``: pymavlink records a
  stream's timestamp *before* comparing the signature, so one forged frame with a far-future
  timestamp would make every genuine frame of that stream look replayed; here the signature is
  checked first, then the timestamp (MAVLink's C library's order, ``mavlink_signature_check``).
* The allow-list of ids accepted unsigned, PX4's (:data:`UNSIGNED_ALLOWED`).
* :meth:`SignatureVerifier.check_frame`: pymavlink's parser returns a frame whose id is outside
  the dialect (``MAVLink_unknown``: PX4's 8, 380, 411) *before* its signature check, so it
  would pass unsigned or wrongly signed. The endpoint runs the same rules on its raw bytes (the
  signature covers header, payload, CRC, link id and timestamp as sent, and needs no
  CRC_EXTRA).

The key never leaves this module in a printable form: :class:`SigningKey`'s ``repr`` and ``str``
show only a key id (a hash prefix, to check that two ends hold the same key).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
from collections import deque
from pathlib import Path
from typing import Any

from groundstation.edges.mavlink.wire import dialect as mavlink2
from groundstation.errors import UsageError

KEY_BYTES = 32
"""A MAVLink signing key is 32 bytes (SETUP_SIGNING.secret_key)."""

EPOCH_2015_UNIX_S = 1_420_070_400
"""2015-01-01 00:00:00 UTC as UNIX time, s: the origin of signing timestamps."""

TIMESTAMP_UNITS_PER_S = 100_000
"""Signing timestamps count 10 us units."""

NEW_STREAM_WINDOW = 60 * TIMESTAMP_UNITS_PER_S
"""A stream seen for the first time is accepted if its timestamp is at most this far behind
ours (one minute, MAVLink's C library and pymavlink)."""

UNSIGNED_ALLOWED: frozenset[int] = frozenset(
    {
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink2.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink2.MAVLINK_MSG_ID_COLLISION,
    }
)
"""Message ids accepted unsigned (or wrongly signed) while signing is on: PX4's
``src/modules/mavlink/mavlink_sign_control.cpp``, ``unsigned_messages[]`` (HEARTBEAT 0 "for
link discovery", RADIO_STATUS 109, ADSB_VEHICLE 246, COLLISION 247; the first version of that
file lacked HEARTBEAT, later ones list it first)."""

REJECTED_REASON = "Invalid signature"
"""pymavlink's ``MAVError`` text (hence ``MAVLink_bad_data.reason``) for a frame refused by the
signature check."""


class SigningKeyError(UsageError):
    """A signing key file that cannot be used (permissions, size, format); the message names the
    file, never its content."""


class SigningKey:
    """A 32-byte MAVLink signing key. ``repr``/``str`` show the key id only."""

    __slots__ = ("_secret", "key_id")

    def __init__(self, secret: bytes) -> None:
        if len(secret) != KEY_BYTES:
            raise SigningKeyError(f"a MAVLink signing key is {KEY_BYTES} bytes, not {len(secret)}")
        if not any(secret):
            # PX4 reads an all-zero key (and timestamp) as "signing off".
            raise SigningKeyError("an all-zero MAVLink signing key means signing off in PX4")
        self._secret = bytes(secret)
        self.key_id: str = hashlib.sha256(b"groundstation mavlink key id\0" + secret).hexdigest()[
            :8
        ]
        """8 hex digits derived from the key: equal ids on both ends mean the same key."""

    @property
    def secret(self) -> bytes:
        """The key bytes (for the pymavlink signing state only)."""
        return self._secret

    def __repr__(self) -> str:
        return f"SigningKey(id={self.key_id})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SigningKey):
            return NotImplemented
        return hmac.compare_digest(self._secret, other._secret)

    def __hash__(self) -> int:
        return hash(self.key_id)

    def __deepcopy__(self, memo: dict[int, Any]) -> SigningKey:
        # dataclasses.asdict deep-copies leaves: keep it the same opaque object.
        return self

    def __reduce__(self) -> Any:
        raise TypeError("a SigningKey is not pickled (it would write the key)")


def load_signing_key(path: str | Path) -> SigningKey:
    """Read a key file: exactly 32 raw bytes, or 64 hex digits (surrounding whitespace allowed).

    The file must be a regular file readable by its owner only, as ssh wants of a private key:
    any group or other permission bit (``mode & 0o077``) is refused. Raises
    :class:`SigningKeyError` (a UsageError: one line, exit 2 on the CLI).
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise SigningKeyError(f"--signing-key {p}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"--signing-key {p}: not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise SigningKeyError(
            f"--signing-key {p}: permissions {mode:04o} are too open (group or others may "
            f"read it): chmod 600 {p}"
        )
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"--signing-key {p}: {exc.strerror or exc}") from None
    if len(data) == KEY_BYTES:
        secret = data
    else:
        text = data.strip()
        try:
            secret = bytes.fromhex(text.decode("ascii")) if len(text) == 2 * KEY_BYTES else b""
        except (UnicodeDecodeError, ValueError):
            secret = b""
        if len(secret) != KEY_BYTES:
            raise SigningKeyError(
                f"--signing-key {p}: must hold {KEY_BYTES} raw bytes or {2 * KEY_BYTES} hex "
                f"digits (it holds {len(data)} bytes)"
            )
    try:
        return SigningKey(secret)
    except SigningKeyError as exc:
        raise SigningKeyError(f"--signing-key {p}: {exc}") from None


def timestamp_at(unix_s: float) -> int:
    """Signing timestamp (10 us units since 2015-01-01 UTC) of UNIX time ``unix_s``."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * TIMESTAMP_UNITS_PER_S))


class SignatureVerifier:
    """The parser's signature check and allow-list, installed by :func:`signing_state`.

    Each frame refused by pymavlink leaves one ``(kind, msg_id)`` in :attr:`rejections`, in
    arrival order: kind ``unsigned``, ``bad_signature``, ``replayed`` (timestamp not after the
    stream's last) or ``stale`` (a new stream more than a minute behind our clock).
    """

    def __init__(self, state: Any, allowed: frozenset[int] = UNSIGNED_ALLOWED) -> None:
        self._state = state
        self._allowed = allowed
        self._failure: str | None = None
        self.rejections: deque[tuple[str, int]] = deque()
        """Refused frames not yet collected by the endpoint."""

    def check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """pymavlink's ``MAVLink.check_signature``: signature first, then timestamp."""
        s = self._state
        link_id = msgbuf[-13]
        ts = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        digest = hashlib.sha256(s.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            self._failure = "bad_signature"
            return False
        stream = (link_id, src_system, src_component)
        last = s.stream_timestamps.get(stream)
        if last is not None and ts <= last:
            self._failure = "replayed"
            return False
        if last is None and ts + NEW_STREAM_WINDOW < s.timestamp:
            self._failure = "stale"
            return False
        s.stream_timestamps[stream] = ts
        s.timestamp = max(s.timestamp, ts)
        self._failure = None
        return True

    def allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        """pymavlink's ``allow_unsigned_callback``: called for every frame that is unsigned or
        failed :meth:`check_signature`."""
        kind = self._refusal(msg_id)
        if kind is None:
            return True
        self.rejections.append((kind, msg_id))
        return False

    def check_frame(self, frame: bytes) -> str | None:
        """The rules pymavlink applies to a frame of a known id, applied to a raw frame it did
        not check (an id outside the dialect): None if accepted, else the rejection kind
        (``unsigned``, ``bad_signature``, ``replayed``, ``stale``). ``frame`` is one whole
        frame, its length already checked by the parser."""
        if frame[0] == mavlink2.PROTOCOL_MARKER_V2:
            msg_id = int.from_bytes(frame[7:10], "little")
            if frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED and self.check_signature(
                bytearray(frame), frame[5], frame[6]
            ):
                return None
        else:  # MAVLink 1 has no signature
            msg_id = frame[5]
        return self._refusal(msg_id)

    def _refusal(self, msg_id: int) -> str | None:
        """A frame unsigned or failing :meth:`check_signature`: None if ``msg_id`` is on the
        allow-list, else why it is refused."""
        kind = self._failure or "unsigned"
        self._failure = None
        return None if msg_id in self._allowed else kind


def signing_state(key: SigningKey, *, link_id: int, unix_s: float) -> tuple[Any, SignatureVerifier]:
    """A pymavlink ``MAVLinkSigning`` that signs outgoing frames with ``key`` on ``link_id``
    starting at the timestamp of ``unix_s``, and the verifier to install on each parser
    (:func:`install_verifier`). One state serves the encoder and the parser of a link, as in
    pymavlink's mavutil, so our timestamps never fall behind a peer's."""
    if not 0 <= link_id <= 255:
        raise ValueError(f"link_id = {link_id}: must be 0..255")
    state = mavlink2.MAVLinkSigning()
    state.secret_key = key.secret
    state.link_id = link_id
    state.timestamp = timestamp_at(unix_s)
    state.sign_outgoing = True
    verifier = SignatureVerifier(state)
    state.allow_unsigned_callback = verifier.allow_unsigned
    return state, verifier


def install_verifier(mav: Any, state: Any, verifier: SignatureVerifier) -> None:
    """Make pymavlink ``MAVLink`` object ``mav`` sign with ``state`` and check with
    ``verifier`` (an instance attribute shadows the class's ``check_signature``)."""
    mav.signing = state
    mav.check_signature = verifier.check_signature
