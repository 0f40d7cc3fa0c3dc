"""MAVLink 2 signing: the ONE place that decides whether an incoming frame is accepted.

The MEC endpoint and the simulated vehicles both attach a :class:`FrameGate` to their
pymavlink ``MAVLink`` objects and pass every decoded message through
:meth:`FrameGate.accept`. Framing, CRC and the SHA-256 signature block stay
pymavlink's; this module only fixes three weaknesses of pymavlink 2.4.x
``MAVLink.check_signature`` (read ``pymavlink/generator/mavgen_python.py``):

1. it stores the stream's timestamp *before* verifying the signature, so one forged
   frame with a high timestamp locks the real sender out (all its frames then look
   like replays). Here the signature is verified first and the stream timestamp is
   advanced only for frames that pass.
2. it accepts any timestamp in the future. Here ``max_future_s`` (default 60 s, the
   spec's new-stream window) bounds it, so even a correctly signed far-future frame
   cannot poison a stream.
3. ``decode`` returns ``MAVLink_unknown`` for unknown message ids *before* any
   signature check; under ``require`` those frames are dropped here.

Outgoing frames are signed by pymavlink with our key and a timestamp (10 us units
since 2015-01-01 UTC) that is strictly increasing and never lags the wall clock.

The gate relies on three pymavlink internals, checked by :func:`check_pymavlink` when a
gate attaches: ``MAVLink.check_signature(msgbuf, srcSystem, srcComponent)`` called by
``decode`` (replaced per object), the ``MAVLinkSigning`` attributes (``secret_key``,
``link_id``, ``sign_outgoing``, ``allow_unsigned_callback``, ``timestamp``) and the BAD_DATA
reason ``"Invalid signature"``. pyproject.toml pins pymavlink to the versions this is
tested on (:data:`TESTED_PYMAVLINK`).

Keys come from a file (``--signing-key-file``) or the ``SWARM_SIGNING_KEY`` environment
variable: 64 hex digits are the raw 32-byte key, anything else is a passphrase hashed
with SHA-256 (the MAVProxy / Mission Planner ``signing setup <passphrase>`` rule).
Keys never appear on a command line or in logs; logs show :attr:`SigningConfig.fingerprint`.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import stat
import threading
import time
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

KEY_ENV = "SWARM_SIGNING_KEY"
EPOCH_2015_S = 1420070400  # MAVLink signing epoch, 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000  # signing timestamps count 10 us ticks
NEW_STREAM_WINDOW_S = 60.0  # spec: a new stream may be at most one minute behind us
_SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED
TESTED_PYMAVLINK = ("2.4.49", "2.4.50")  # keep in step with the pin in pyproject.toml
_SIGNING_ATTRS = ("secret_key", "link_id", "sign_outgoing", "allow_unsigned_callback", "timestamp", "stream_timestamps")
REASONS = ("accepted", "unsigned", "bad_signature", "replay", "future_timestamp", "unknown_id", "malformed")


def check_pymavlink(mav: Any) -> None:
    """Raise RuntimeError (one line) if ``mav`` lacks the pymavlink internals the gate patches."""
    import inspect

    check = getattr(type(mav), "check_signature", None)
    params = list(inspect.signature(check).parameters) if callable(check) else []
    missing = [a for a in _SIGNING_ATTRS if not hasattr(getattr(mav, "signing", None), a)]
    if params[1:] != ["msgbuf", "srcSystem", "srcComponent"] or missing:
        import pymavlink

        raise RuntimeError(f"pymavlink {getattr(pymavlink, '__version__', '?')}: signing hooks changed "
                           f"(check_signature{tuple(params[1:])}, missing {missing}); the gate is tested on "
                           f"pymavlink {', '.join(TESTED_PYMAVLINK)} (docs/drop-in.md)")


class SigningError(ValueError):
    """A signing key that cannot be loaded. Carries where it came from, never the key."""

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")


def now_ticks(now_s: float | None = None) -> int:
    """Current MAVLink signing time: 10 us ticks since 2015-01-01 UTC."""
    t = time.time() if now_s is None else now_s
    return int(max(t - EPOCH_2015_S, 0.0) * TICKS_PER_S)


def key_from_passphrase(passphrase: str) -> bytes:
    """32-byte key = SHA-256 of the passphrase (MAVProxy ``signing setup`` compatible)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def parse_secret(text: str, source: str) -> bytes:
    """64 hex digits -> raw key; any other non-empty text -> passphrase key."""
    secret = text.strip()
    if not secret:
        raise SigningError(source, "empty signing key")
    if len(secret) == 64:
        try:
            return bytes.fromhex(secret)
        except ValueError:
            pass
    return key_from_passphrase(secret)


def fingerprint(key: bytes) -> str:
    """Short public identifier of a key for logs (domain-separated hash, 16 hex digits)."""
    return hashlib.sha256(b"swarm-dt signing fingerprint\x00" + key).hexdigest()[:16]


@dataclass(frozen=True)
class SigningConfig:
    """Signing set-up of one endpoint. ``key`` None = no signing (accept unsigned)."""

    key: bytes | None = field(default=None, repr=False)
    require: bool = False
    link_id: int = 1
    max_future_s: float | None = NEW_STREAM_WINDOW_S

    def __post_init__(self) -> None:
        if self.key is not None and len(self.key) != 32:
            raise SigningError("signing config", f"key must be 32 bytes, got {len(self.key)}")
        if self.require and self.key is None:
            raise SigningError("signing config", "--require-signing needs a key (--signing-key-file or $" + KEY_ENV + ")")
        if not 0 <= self.link_id <= 255:
            raise SigningError("signing config", f"link_id must be 0..255, got {self.link_id}")

    @property
    def fingerprint(self) -> str:
        return fingerprint(self.key) if self.key is not None else "none"

    def describe(self) -> str:
        """One log line, without the key."""
        if self.key is None:
            return "signing off"
        return f"signing key {self.fingerprint} link_id {self.link_id}" + (" (required)" if self.require else " (unsigned accepted)")

    def child_env(self) -> dict[str, str]:
        """Environment entries that hand this key to a child process (never argv)."""
        return {KEY_ENV: self.key.hex()} if self.key is not None else {}


def load_key(mission: str | None = None, key_file: str | Path | None = None,
             env: Mapping[str, str] | None = None) -> bytes | None:
    """The mission's key from ``key_file``, else ``$SWARM_SIGNING_KEY``, else None.

    ``mission`` names the mission in log lines only. A key file readable by group or
    others is used but logged as a warning.
    """
    env = os.environ if env is None else env
    where = f" for mission {mission}" if mission else ""
    if key_file is not None:
        path = Path(key_file)
        try:
            text = path.read_text(encoding="utf-8")
            mode = path.stat().st_mode
        except FileNotFoundError:
            raise SigningError(str(path), "signing key file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise SigningError(str(path), f"unreadable signing key file ({exc.__class__.__name__})") from None
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            log.warning("signing key file %s is accessible by group/others; chmod 600 it", path)
        key = parse_secret(text, str(path))
        log.info("signing key %s loaded from file %s%s", fingerprint(key), path, where)
        return key
    text = env.get(KEY_ENV)
    if text:
        key = parse_secret(text, f"${KEY_ENV}")
        log.info("signing key %s loaded from $%s%s", fingerprint(key), KEY_ENV, where)
        return key
    return None


def config_from(mission: str | None, key_file: str | Path | None, require: bool, link_id: int = 1,
                env: Mapping[str, str] | None = None) -> SigningConfig:
    """:class:`SigningConfig` from CLI-style inputs (raises :class:`SigningError`)."""
    return SigningConfig(key=load_key(mission, key_file, env), require=require, link_id=link_id)


def add_signing_arguments(parser: Any) -> None:
    """Add ``--require-signing`` and ``--signing-key-file`` to an argparse parser."""
    parser.add_argument("--require-signing", action="store_true",
                        help="reject unsigned, wrongly signed, replayed and unknown-id frames")
    parser.add_argument("--signing-key-file", metavar="FILE", default=None,
                        help=f"file holding the key (64 hex digits) or a passphrase; default ${KEY_ENV}")


@dataclass(frozen=True)
class Verdict:
    """Outcome of one incoming frame: accepted or not, and why."""

    accepted: bool
    reason: str
    sysid: int = 0
    compid: int = 0


class _GateClock:
    """Outgoing signing timestamp shared by every MAVLink object of one gate."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ticks = 0

    def get(self) -> int:
        with self._lock:
            self._ticks = max(self._ticks, now_ticks())
            return self._ticks

    def set(self, ticks: int) -> None:
        with self._lock:
            self._ticks = max(self._ticks, int(ticks))


class _ClockedSigning:
    """Drop-in for pymavlink's ``MAVLinkSigning`` whose ``timestamp`` follows the gate clock.

    pymavlink's ``sign_packet`` reads ``timestamp`` then does ``timestamp += 1``; with
    this property every frame gets a strictly larger value that never lags real time.
    """

    def __init__(self, old: Any, clock: _GateClock) -> None:
        self.__dict__.update({k: v for k, v in vars(old).items() if k != "timestamp"})
        self._clock = clock

    @property
    def timestamp(self) -> int:
        return self._clock.get()

    @timestamp.setter
    def timestamp(self, ticks: int) -> None:
        self._clock.set(ticks)


class FrameGate:
    """Stateful accept/reject decision for incoming frames, with counters and logging.

    ``attach(mav)`` sets up outgoing signing and replaces the object's signature
    check; ``accept(msg)`` classifies every message that object decodes. One gate
    may serve several MAVLink objects (replay state is per (link_id, sysid, compid)).
    """

    def __init__(self, config: SigningConfig | None = None, name: str = "mavlink") -> None:
        self.config = config or SigningConfig()
        self.name = name
        self.counters: Counter[str] = Counter({r: 0 for r in REASONS})
        self._streams: dict[tuple[int, int, int], int] = {}
        self._clock = _GateClock()
        self._failed: dict[bytes, str] = {}  # frame bytes -> reason, consumed by accept()
        self._verified: dict[bytes, str] = {}  # frames our hook verified, consumed by accept()
        self._tls = threading.local()
        self._lock = threading.Lock()
        self._log = logging.getLogger(f"{__name__}.{name}")

    # -- set-up -----------------------------------------------------------------
    def attach(self, mav: Any) -> Any:
        """Configure a pymavlink ``MAVLink`` object (``conn.mav``) for this gate; returns it."""
        mav.robust_parsing = True  # rejections surface as BAD_DATA, never as exceptions
        if self.config.key is None:
            return mav
        if not isinstance(mav.signing, _ClockedSigning):
            check_pymavlink(mav)
        signing = mav.signing if isinstance(mav.signing, _ClockedSigning) else _ClockedSigning(mav.signing, self._clock)
        signing.secret_key = self.config.key
        signing.link_id = self.config.link_id
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = self._allow_unsigned
        mav.signing = signing
        mav.check_signature = self._check_signature  # instance attribute shadows the method
        return mav

    # -- pymavlink hooks --------------------------------------------------------
    def _verify(self, msgbuf: bytes, src_system: int, src_component: int) -> str | None:
        """Signature first, then the stream timestamp; state changes only on success."""
        key = self.config.key
        if len(msgbuf) < 10 + 2 + 13:
            return "malformed"
        link_id = msgbuf[-13]
        ticks = int.from_bytes(msgbuf[-12:-6], "little")
        expected = hashlib.sha256(key + msgbuf[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, msgbuf[-6:]):
            return "bad_signature"
        stream = (link_id, src_system, src_component)
        local = self._clock.get()
        with self._lock:
            last = self._streams.get(stream)
            if last is not None and ticks <= last:
                return "replay"
            if last is None and ticks + int(NEW_STREAM_WINDOW_S * TICKS_PER_S) < local:
                return "replay"  # new stream older than the spec's one-minute window
            if self.config.max_future_s is not None and ticks > local + int(self.config.max_future_s * TICKS_PER_S):
                return "future_timestamp"
            self._streams[stream] = ticks
        self._clock.set(ticks)  # spec: next send uses max(ours, received)
        return None

    @staticmethod
    def _remember(table: dict[bytes, str], raw: bytes, value: str) -> None:
        if len(table) > 1024:  # frames never offered to accept(): bound the memory
            table.clear()
        table[raw] = value

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """Replacement for ``MAVLink.check_signature`` on attached objects."""
        raw = bytes(msgbuf)
        reason = self._verify(raw, src_system, src_component)
        with self._lock:
            self._remember(self._failed if reason else self._verified, raw, reason or "accepted")
        if reason is None:
            return True
        self._tls.failed_signed = True
        return False

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        """pymavlink calls this for unsigned frames and after a failed signature check."""
        if getattr(self._tls, "failed_signed", False):
            self._tls.failed_signed = False
            return False  # a signed frame that failed is never let through
        return not self.config.require

    # -- decisions --------------------------------------------------------------
    def accept(self, msg: Any) -> Verdict:
        """Classify one decoded message (attached parser or not); counted, rejections logged."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            raw = bytes(getattr(msg, "data", b""))
            if str(getattr(msg, "reason", "")) == "Invalid signature":
                with self._lock:
                    reason = self._failed.pop(raw, None)
                if reason is None:
                    reason = "bad_signature" if _is_signed(raw) else "unsigned"
            else:
                reason = "malformed"
            return self._reject(reason, *_src_of(raw), detail=str(getattr(msg, "reason", "")))
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if mtype.startswith("UNKNOWN_"):
            return self._reject("unknown_id", sysid, compid, detail=mtype, quiet=self.config.key is None)
        if self.config.key is not None:
            reason = self._signature_verdict(msg, sysid, compid)
            if reason is not None:
                return self._reject(reason, sysid, compid, detail=mtype)
        self.counters["accepted"] += 1
        return Verdict(True, "accepted", sysid, compid)

    def _signature_verdict(self, msg: Any, sysid: int, compid: int) -> str | None:
        """Verdict on a decoded frame, also when its parser was never attached (no key in it)."""
        raw = bytes(msg.get_msgbuf())
        if not _is_signed(raw):
            return "unsigned" if self.config.require else None
        with self._lock:
            if self._verified.pop(raw, None) is not None:
                return None  # already verified by our hook inside pymavlink's decode
        return self._verify(raw, sysid, compid)

    def accepted(self, mav: Any, data: bytes) -> Iterator[Any]:
        """Parse one datagram with an attached ``mav``; yield only the accepted messages."""
        for msg in mav.parse_buffer(data) or ():
            if self.accept(msg).accepted:
                yield msg

    def _reject(self, reason: str, sysid: int, compid: int, detail: str = "", quiet: bool = False) -> Verdict:
        self.counters[reason] += 1
        n = self.counters[reason]
        level = logging.DEBUG if quiet or (n & (n - 1)) else logging.WARNING  # 1, 2, 4, 8, ... at WARNING
        self._log.log(level, "rejected frame from sysid %d compid %d: %s%s (%d %s so far)",
                      sysid, compid, reason, f" [{detail}]" if detail else "", n, reason)
        return Verdict(False, reason, sysid, compid)

    def rejected_total(self) -> int:
        return sum(v for k, v in self.counters.items() if k != "accepted")

    def summary(self) -> dict[str, int]:
        """Counters by reason (JSON-ready)."""
        return {r: int(self.counters[r]) for r in REASONS}


def apply_to(mav: Any, config: SigningConfig, name: str = "mavlink") -> FrameGate:
    """Attach a new :class:`FrameGate` for ``config`` to ``mav`` and return the gate."""
    gate = FrameGate(config, name)
    gate.attach(mav)
    return gate


def _is_signed(raw: bytes) -> bool:
    return len(raw) > 2 and raw[0] == 0xFD and bool(raw[2] & _SIGNED_FLAG)


def _src_of(raw: bytes) -> tuple[int, int]:
    if len(raw) >= 7 and raw[0] == 0xFD:
        return raw[5], raw[6]
    if len(raw) >= 5 and raw[0] == 0xFE:
        return raw[3], raw[4]
    return 0, 0


__all__ = [
    "KEY_ENV", "REASONS", "TESTED_PYMAVLINK", "FrameGate", "check_pymavlink", "SigningConfig", "SigningError", "Verdict", "add_signing_arguments",
    "apply_to", "config_from", "fingerprint", "key_from_passphrase", "load_key", "now_ticks", "parse_secret",
]
