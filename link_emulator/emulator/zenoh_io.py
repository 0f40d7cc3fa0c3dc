"""The Zenoh side behind a small ``Bus`` interface (publish / subscribe / close)."""

from __future__ import annotations

import json
import re
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol

import zenoh

log = logging.getLogger(__name__)

Callback = Callable[[str, bytes, "bytes | None"], None]


class Bus(Protocol):
    """What the edges need from a pub/sub transport."""

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None, *, lossless: bool = True,
                remote_only: bool = False) -> None: ...

    def subscribe(self, key_expr: str, callback: Callback) -> None: ...

    def remote_wanted(self, key: str, lossless: bool = True) -> bool:
        """Whether a ``remote_only`` publish on ``key`` may reach anyone (True when unknown)."""
        ...

    def close(self) -> None: ...


class BusError(RuntimeError):
    """The transport could not be opened; carries the endpoints tried."""

    def __init__(self, problem: str, listen: Sequence[str], connect: Sequence[str]) -> None:
        super().__init__(f"zenoh: {problem} (listen {list(listen) or '-'}, connect {list(connect) or '-'})")
        self.listen, self.connect = list(listen), list(connect)


def session_mode(listen: Sequence[str], connect: Sequence[str], mode: str = "auto") -> str:
    """``auto``: a session that only connects is a client (works through routers and
    listening peers alike); one that listens is a peer."""
    if mode != "auto":
        return mode
    return "client" if connect and not listen else "peer"


def zenoh_config(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "auto") -> zenoh.Config:
    """Config with explicit endpoints and multicast scouting off."""
    mode = session_mode(listen, connect, mode)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if any(e.endswith(":0") for e in listen):  # port from the OS: the admin space tells which (locators())
        cfg.insert_json5("adminspace", json.dumps({"enabled": True, "permissions": {"read": True, "write": False}}))
    return cfg


def session_locators(session: zenoh.Session, timeout_s: float = 5.0) -> list[str]:
    """The endpoints ``session`` actually listens on (read from its own admin space, so a
    ``tcp/HOST:0`` listener reports the port the OS gave it)."""
    zid = str(session.info.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        try:
            info = json.loads(reply.ok.payload.to_string())
        except (AttributeError, ValueError, TypeError):
            continue
        if isinstance(info, dict) and info.get("locators"):
            return [str(x) for x in info["locators"]]
    return []


def _short(exc: Exception) -> str:
    """First clause of a Zenoh error, without the Rust source locations."""
    text = (str(exc).splitlines() or ["cannot open session"])[0]
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", text)
    return text.replace("[", "").replace("]", "").strip() or "cannot open session"


class ZenohBus:
    """One Zenoh session; publishers declared once per key; callbacks never raise into Zenoh."""

    def __init__(self, listen: Sequence[str] = (), connect: Sequence[str] = (), name: str = "bus", mode: str = "auto") -> None:
        self.name = name
        self.listen, self.connect = tuple(listen), tuple(connect)
        self.mode = session_mode(listen, connect, mode)
        try:
            self._session = zenoh.open(zenoh_config(listen, connect, self.mode))
        except zenoh.ZError as exc:
            raise BusError(_short(exc), listen, connect) from None
        self._pubs: dict[tuple[str, bool, bool], zenoh.Publisher] = {}  # (key, lossless, remote_only)
        self._subs: list = []
        self._listeners: list = []  # matching listeners of the remote-only publishers (kept alive)
        self._remote_match: dict[tuple[str, bool], bool] = {}  # (key, lossless) -> another session subscribes
        self._lock = threading.Lock()
        self._closed = False
        self.callback_errors = 0

    def locators(self) -> list[str]:
        """The endpoints this session listens on, ports from the OS resolved (``session_locators``)."""
        return session_locators(self._session)

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None, *, lossless: bool = True,
                remote_only: bool = False) -> None:
        """Put ``payload``; ``lossless`` blocks on congestion instead of dropping (link traffic);
        ``remote_only``: other sessions only (this session's subscriber got it by a direct call)."""
        pub = self._pubs.get((key, lossless, remote_only))
        if pub is None:
            self.publish_declare(key, lossless, remote_only)
            pub = self._pubs.get((key, lossless, remote_only))
            if pub is None:  # closed
                return
        if remote_only and not self._remote_match.get((key, lossless), True):
            return  # no other session subscribes: a put would go nowhere (0.7 us per datagram saved)
        try:
            pub.put(payload, attachment=attachment)
        except zenoh.ZError:
            if not self._closed:
                raise

    def remote_wanted(self, key: str, lossless: bool = True) -> bool:
        """False while no other session subscribes to ``key`` (known once a remote-only
        publisher of it is declared; True before, so the first publish declares it)."""
        return self._remote_match.get((key, lossless), True)

    def wait_matching(self, key: str, timeout_s: float = 3.0, lossless: bool = True) -> bool:
        """Wait until some subscriber (local or remote) matches ``key``; False on timeout."""
        self.publish_declare(key, lossless)
        pub = self._pubs[(key, lossless, False)]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pub.matching_status:
                return True
            time.sleep(0.005)
        return False

    def publish_declare(self, key: str, lossless: bool = True, remote_only: bool = False) -> None:
        with self._lock:
            if (key, lossless, remote_only) not in self._pubs and not self._closed:
                cc = zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP
                where = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
                pub = self._session.declare_publisher(key, congestion_control=cc, express=True, allowed_destination=where)
                if remote_only:
                    self._watch_remote(pub, (key, lossless))
                self._pubs[(key, lossless, remote_only)] = pub

    def _watch_remote(self, pub: zenoh.Publisher, slot: tuple[str, bool]) -> None:
        """Track whether another session subscribes to a remote-only publisher's key (Zenoh's
        matching status, which for ``Locality.REMOTE`` counts remote subscribers only), so
        ``publish`` skips puts nobody gets. A subscriber that just appeared may miss the
        samples of the moment before Zenoh's listener callback runs (observers only: the
        datagram path does not go through these puts)."""
        def on_status(status) -> None:
            self._remote_match[slot] = bool(status.matching)

        try:
            self._listeners.append(pub.declare_matching_listener(on_status))
            self._remote_match[slot] = bool(pub.matching_status.matching)
        except (zenoh.ZError, AttributeError):  # no matching status in this Zenoh: always put
            self._remote_match[slot] = True

    def subscribe(self, key_expr: str, callback: Callback) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            if self._closed:
                return
            try:
                att = sample.attachment
                callback(str(sample.key_expr), sample.payload.to_bytes(), None if att is None else att.to_bytes())
            except Exception:
                self.callback_errors += 1
                if not self._closed:
                    log.exception("%s: subscriber callback on %s failed", self.name, sample.key_expr)

        with self._lock:
            self._subs.append(self._session.declare_subscriber(key_expr, on_sample))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subs, self._subs = self._subs, []
            pubs, self._pubs = list(self._pubs.values()), {}
            listeners, self._listeners = self._listeners, []
        for ent in listeners + subs + pubs:
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        self._session.close()
