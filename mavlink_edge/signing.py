"""MAVLink 2 signing, one implementation for both ends of a link: the key derivation from a
secret, and the set-up of a pymavlink encoder/decoder pair (outgoing frames signed; incoming
frames unsigned or wrongly signed dropped), with the replay window guarded against forged
frames."""

from __future__ import annotations

import hashlib
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

SIGNING_EPOCH_S = 1420070400  # 2015-01-01, the MAVLink 2 signing timestamp epoch


def signing_key(secret: str) -> bytes:
    """The 32-byte MAVLink 2 signing key: 64 hex digits as is, anything else SHA-256 hashed."""
    try:
        raw = bytes.fromhex(secret)
        if len(raw) == 32:
            return raw
    except ValueError:
        pass
    return hashlib.sha256(secret.encode()).digest()


def guard_replay_window(dec: mav.MAVLink) -> None:
    """Make a forged frame unable to move the replay window of a pymavlink decoder.

    pymavlink's ``check_signature`` records a frame's signing timestamp for its stream *before*
    it checks the signature, so one wrongly signed frame with a future timestamp would make every
    genuine frame after it a "replay" — a stranger could blind the link. The timestamp is put back
    when the check fails.
    """
    check = dec.check_signature

    def checked(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        key = (msgbuf[-13], src_system, src_component)
        before = dec.signing.stream_timestamps.get(key)
        ok = bool(check(msgbuf, src_system, src_component))
        if not ok:
            if before is None:
                dec.signing.stream_timestamps.pop(key, None)
            else:
                dec.signing.stream_timestamps[key] = before
        return ok

    dec.check_signature = checked


def setup_signing(enc: mav.MAVLink, dec: mav.MAVLink, key: bytes, link_id: int,
                  accept_unsigned: bool) -> None:
    """Sign everything ``enc`` sends; make ``dec`` drop frames unsigned (unless
    ``accept_unsigned``) or not signed with ``key``."""
    for m in (enc, dec):
        m.signing.secret_key = key
        m.signing.link_id = link_id
        m.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
    enc.signing.sign_outgoing = True
    dec.signing.allow_unsigned_callback = lambda _m, _id: accept_unsigned
    guard_replay_window(dec)
