"""Zenoh mutual TLS and access control for the swarm's identities (verified with eclipse-zenoh 1.10.2).

Every node of a secure run (router, UAV peers, bridge peer, ground clients) gets three
additions to the settings of `zenflock.net.zconfig`:

1. ``tls/`` endpoints only, and ``transport/link/protocols: ["tls"]`` so a ``tcp/``
   endpoint cannot be opened or accepted by mistake;
2. ``transport/link/tls``: the identity's certificate and key for both directions
   (a peer is a TLS server for the peers that dial it and a TLS client towards the
   router and the peers it dials), the swarm CA, ``enable_mtls: true`` (the listener
   demands a client certificate signed by the CA). ``verify_name_on_connect`` is off by
   default: the CA is private to the swarm and rights are bound to the certificate's CN by
   the ACL, not to a host name; gossiped locators are IP addresses that change with every
   container. The leaf certificates still carry localhost/127.0.0.1 and the identity as
   SANs, so it can be turned on where names are stable;
3. ``access_control``: default deny, one subject per identity matched on the remote's
   certificate CN (zenoh takes the client certificate's CN at the listener and the server
   certificate's CN at the connector), and per subject rules for both flows.

The ACL is the same at every node and is written from the point of view of the remote:
*ingress* rules say what a remote identity may send us (its puts, tokens, queryables,
replies, subscriptions, queries), *egress* rules what we may send it (data and tokens it
may read, replies to queries it may make); our own declarations and queries go out
freely (the receiving node decides). Zenoh matches a rule when its key expression
*includes* the message's (a subscriber on ``uav/*/state`` needs a rule ``uav/*/state``
or wider). Each node therefore enforces the rules on what it receives itself: UAV-to-UAV
traffic never passes the router.

Wide subscriptions (verified with 1.10.2, tests/test_security_wide_subscriptions.py): a
subscriber's declaration is checked twice, at its own node's egress (``egress-own-
subscriptions``) and at the receiving node's ingress (``<identity>-in-subscribe``), and a
rule on ``zenflock/<swarm>/**`` does not include ``zenflock/**`` or ``**``, so a tool
subscribing to ``zenflock/**`` with the generated client config used to receive nothing,
without a word (its own node dropped the declaration). Declarations of subscribers,
liveliness subscribers and liveliness queries therefore go out on any key expression
(`WIDE`, ``**``), and gcs and observer may declare them on ``**`` at the router: what such
a subscriber receives is still limited by the sending node's *egress* data rules
(``out-data``, ``out-token``: R/** and RR/**), so ``zenflock/**`` or ``**`` delivers the
swarm's samples and tokens and nothing else. (A peer sends every put to its router
whether or not anything subscribed, so the router's relay of a client subscription needs
no rule at the peers in 1.10.2; the router subject may declare on ``**`` there anyway.)

Grants (``R`` = ``zenflock/<swarm>``):

| identity  | put/delete, tokens          | queryables + replies                     | receives data / tokens                           | declares subscribers / watches on | query                                  |
|-----------|-----------------------------|------------------------------------------|--------------------------------------------------|-----------------------------------|----------------------------------------|
| uav<k>    | R/uav/k/**                  | R/uav/k/{status,clock}, R/cmd/{leader,formation,swarm} | R/uav/*/{state,leader}, R/sim/obstacle/*, R/sim/clock / R/uav/*/alive, R/gcs/*/alive, R/sim/alive | the same as it receives | R/uav/*/{state,alive,clock}, R/sim/obstacle/*, R/sim/clock |
| bridge    | R/sim/**                    | R/sim/cmd                                | - / R/uav/*/alive                                 | the same as it receives           | -                                      |
| gcs       | tokens R/gcs/*/alive        | -                                        | R/**, RR/** / R/**, RR/**                        | ** / **                           | R/cmd/{leader,formation,swarm}, R/sim/cmd, R/uav/*/status, RR/uav/*/status |
| observer  | -                           | -                                        | R/**, RR/** / R/**, RR/**                        | ** / **                           | R/uav/*/status, RR/uav/*/status        |
| replay    | RR/**                       | RR/**                                    | -                                                | -                                 | -                                      |
| router    | R/**, RR/** (relay)         | R/**, RR/** (relay)                      | R/**, RR/** / R/**, RR/**                        | ** / ** (relay)                   | R/**, RR/** (relay)                    |

"receives" are the egress rules of every node towards that identity (``out-data``,
``out-token``), "declares" the ingress rules on its subscriber and liveliness subscriber
declarations and liveliness queries (``in-subscribe``, ``in-watch``; `Grants.subscribe_decl`).

``RR`` = ``zenflock/<swarm>-replay`` (`replay_swarm`): a replay writes there and nowhere
else; gcs (which also reads RR/** and queries RR/uav/*/status) and observer read it.

The router is a trusted relay: Zenoh carries no end-to-end origin, so a query from the
ground station reaches the leader as a query from the router's identity. The router's
own copy of the ACL is what stops an observer's or a UAV's client-side command; peers
accept relayed traffic only from the router's certificate.

Refusals: Zenoh (1.10.2) has no programmatic counter of ACL refusals (no API, no admin
space entry). Its access-control interceptor logs each decision at TRACE, target
``zenoh::net::routing::interceptor::access_control``, as ``<remote zid> on <subject> is
unauthorized to <Action> (<flow>) on <key>`` (or ``Using cached result: <zid> is
unauthorized ...`` for a declared key), and the interceptor chain logs ``Msg
intercepted!`` (target ``zenoh::net::routing::interceptor``) on the same thread right
after each message it drops. Decisions are also logged when zenoh pre-computes the
permissions of a newly declared key (every action, no drop), so only a decision that is
followed by ``Msg intercepted!`` on its thread is a refusal: that is what
`AclDenialCounter` counts. A node that wants the count initialises Zenoh's logger with
`ACL_LOG_FILTER` (zenoh-python only logs after ``zenoh.init_log_from_env_or`` /
``try_init_log_from_env``; zenoh-python then writes its log to fd 1, stdout) and feeds
those lines to the counter (`ZenohLogTap` does that in-process and keeps the lines out of
the process's own stdout; a launcher can read the child's log file instead).
`ACL_DROP_LOG_FILTER` logs only the ``Msg intercepted!`` lines: a cheaper count without
the keys. A remote that
matches no subject at all is denied too; with mutual TLS it cannot connect at all.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import os
import re
import sys
import threading
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from zenflock import keys
from zenflock.errors import ConfigError
from zenflock.net.zconfig import _set_path, client_settings, peer_settings, router_settings
from zenflock.security.pki import (
    BRIDGE,
    GCS,
    OBSERVER,
    REPLAY,
    ROUTER,
    Credentials,
    credentials,
    parse_identity,
    uav_identity,
)

__all__ = [
    "ACL_DROP_LOG_FILTER",
    "ACL_LOG_FILTER",
    "DEFAULT_SECURE_PEER_LISTEN",
    "DEFAULT_SECURE_ROUTER_ENDPOINT",
    "AclDenial",
    "AclDenialCounter",
    "Grants",
    "ZenohLogTap",
    "counting_denials",
    "grants",
    "lines_counter",
    "parse_denial",
    "replay_swarm",
    "secure_client_settings",
    "secure_peer_settings",
    "secure_router_settings",
    "secure_settings",
    "swarm_acl",
    "tls_settings",
]

DEFAULT_SECURE_ROUTER_ENDPOINT = "tls/127.0.0.1:7447"
DEFAULT_SECURE_PEER_LISTEN = "tls/127.0.0.1:0"
#: ``RUST_LOG`` filter that makes Zenoh log every ACL refusal (and little else).
ACL_LOG_FILTER = "error,zenoh::net::routing::interceptor=trace"
#: Only the drops (one line per refused message, no key): cheaper than `ACL_LOG_FILTER`.
ACL_DROP_LOG_FILTER = "error,zenoh::net::routing::interceptor=trace,zenoh::net::routing::interceptor::access_control=off"

# Zenoh's AclMessage names (zenoh-config 1.10).
_PUT = ("put", "delete")
_TOKEN = ("liveliness_token",)
_SERVE = ("declare_queryable", "reply")
_SUBSCRIBE = ("declare_subscriber",)
_WATCH = ("declare_liveliness_subscriber", "liveliness_query")
_QUERY = ("query",)
#: What the ground identities (and the router relaying for them) may declare subscribers and
#: liveliness subscribers on: any key expression; what they receive stays the swarm's.
WIDE = ("**",)
# Our own declarations and queries (checked at our egress, decided by the receiver's
# ingress): subscribers, liveliness subscribers and liveliness queries on any key
# expression (`WIDE`), queryables and gets in the swarm's two trees.
_OWN_SUBSCRIPTIONS = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
_OWN_DECLARATIONS = ("declare_queryable", "query")


@dataclasses.dataclass(frozen=True)
class Grants:
    """What one identity may do, as Zenoh key expressions (see the module table).

    `subscribe` / `watch` are what it may *receive* (the samples and tokens a node sends
    it); the key expressions it may *declare* its subscribers / liveliness subscribers
    and liveliness queries on are `subscribe_on` / `watch_on`, the same unless given (a
    wider declaration, e.g. ``**``, still receives only what `subscribe` / `watch` allow:
    see `subscribe_decl`).
    """

    put: tuple[str, ...] = ()  # put and delete
    token: tuple[str, ...] = ()  # liveliness tokens it may hold
    serve: tuple[str, ...] = ()  # queryables it may declare and the keys it may reply on
    subscribe: tuple[str, ...] = ()  # the data it may receive
    watch: tuple[str, ...] = ()  # the liveliness tokens it may see
    query: tuple[str, ...] = ()  # gets
    subscribe_on: tuple[str, ...] = ()  # subscriber declarations (default: `subscribe`)
    watch_on: tuple[str, ...] = ()  # liveliness subscribers and queries (default: `watch`)

    @property
    def subscribe_decl(self) -> tuple[str, ...]:
        """The key expressions its subscriber declarations may use."""
        return self.subscribe_on or self.subscribe

    @property
    def watch_decl(self) -> tuple[str, ...]:
        """The key expressions its liveliness subscribers and liveliness queries may use."""
        return self.watch_on or self.watch


def replay_swarm(swarm: str) -> str:
    """The swarm id a replay of `swarm` goes into under access control: ``<swarm>-replay``."""
    return keys.validate_swarm(f"{keys.validate_swarm(swarm)}-replay")


def grants(identity: str, swarm: str) -> Grants:
    """The grants of `identity` in `swarm` (PkiError for an unknown identity).

    The ground station and the observer also read ``<swarm>-replay`` (see `replay_swarm`),
    the only place the ``replay`` identity may write.
    """
    role, uid = parse_identity(identity)
    r = f"{keys.ROOT}/{keys.validate_swarm(swarm)}"
    rr = f"{keys.ROOT}/{replay_swarm(swarm)}"
    everything = (f"{r}/**", f"{rr}/**")
    if role == "uav":
        assert uid is not None
        own = (f"{r}/uav/{uid}/**",)
        reads = (f"{r}/uav/*/state", f"{r}/uav/*/leader", f"{r}/sim/obstacle/*", f"{r}/sim/clock")
        return Grants(
            put=own,
            token=own,
            serve=(keys.status(swarm, uid), keys.clock(swarm, uid), keys.cmd_leader(swarm),
                   keys.cmd_formation(swarm), keys.cmd_swarm(swarm),
                   *(keys.formation_cmd(swarm, "*", k) for k in keys.FORMATION_COMMANDS)),
            subscribe=reads,
            watch=(keys.all_alive(swarm), keys.all_gcs_alive(swarm), f"{r}/sim/alive"),
            query=(keys.all_states(swarm), keys.all_alive(swarm), f"{r}/uav/*/clock", keys.all_obstacles(swarm),
                   keys.sim_clock(swarm)),
        )
    if role == BRIDGE:
        return Grants(put=(f"{r}/sim/**",), token=(f"{r}/sim/**",), serve=(keys.sim_cmd(swarm),),
                      watch=(keys.all_alive(swarm),))
    if role == GCS:
        return Grants(
            token=(keys.all_gcs_alive(swarm),),
            subscribe=everything,
            watch=everything,
            subscribe_on=WIDE,
            watch_on=WIDE,
            query=(keys.cmd_leader(swarm), keys.cmd_formation(swarm), keys.cmd_swarm(swarm),
                   *(keys.formation_cmd(swarm, "*", k) for k in keys.FORMATION_COMMANDS),
                   keys.sim_cmd(swarm), keys.all_status(swarm), f"{rr}/uav/*/status"),
        )
    if role == OBSERVER:
        return Grants(subscribe=everything, watch=everything, subscribe_on=WIDE, watch_on=WIDE,
                      query=(keys.all_status(swarm), f"{rr}/uav/*/status"))
    if role == REPLAY:
        return Grants(put=(f"{rr}/**",), token=(f"{rr}/**",), serve=(f"{rr}/**",))
    assert role == ROUTER
    return Grants(put=everything, token=everything, serve=everything, subscribe=everything,
                  watch=everything, query=everything, subscribe_on=WIDE, watch_on=WIDE)


def _rule(rid: str, flow: str, messages: Sequence[str], key_exprs: Sequence[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": list(key_exprs)}


def swarm_acl(swarm: str, uav_ids: Iterable[int]) -> dict[str, Any]:
    """The ``access_control`` block of every node of `swarm` (default deny).

    `uav_ids`: the UAVs that get a subject (``uav<k>``); a certificate of a UAV that is
    not listed gets nothing at all.
    """
    keys.validate_swarm(swarm)
    identities = [uav_identity(u) for u in sorted({keys.validate_uav_id(u) for u in uav_ids})]
    identities += [BRIDGE, GCS, OBSERVER, REPLAY, ROUTER]
    everything = [f"{keys.ROOT}/{swarm}/**", f"{keys.ROOT}/{replay_swarm(swarm)}/**"]
    rules: list[dict[str, Any]] = [_rule("egress-own-subscriptions", "egress", _OWN_SUBSCRIPTIONS, WIDE),
                                   _rule("egress-own-declarations", "egress", _OWN_DECLARATIONS, everything)]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for ident in identities:
        g = grants(ident, swarm)
        ids: list[str] = []

        def add(name: str, flow: str, messages: Sequence[str], key_exprs: Sequence[str], ident: str = ident,
                ids: list[str] = ids) -> None:
            if key_exprs:
                rid = f"{ident}-{name}"
                rules.append(_rule(rid, flow, messages, key_exprs))
                ids.append(rid)

        # What the remote may send us.
        add("in-put", "ingress", _PUT, g.put)
        add("in-token", "ingress", _TOKEN, g.token)
        add("in-serve", "ingress", _SERVE, g.serve)
        add("in-subscribe", "ingress", _SUBSCRIBE, g.subscribe_decl)
        add("in-watch", "ingress", _WATCH, g.watch_decl)
        add("in-query", "ingress", _QUERY, g.query)
        # What we may send the remote: data it may read, replies to queries it may make.
        add("out-data", "egress", _PUT, g.subscribe)
        add("out-token", "egress", _TOKEN, g.watch)
        add("out-reply", "egress", ("reply",), g.query)
        subjects.append({"id": ident, "cert_common_names": [ident]})
        policies.append({"id": f"{ident}-policy", "rules": ["egress-own-subscriptions", "egress-own-declarations", *ids],
                         "subjects": [ident]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def tls_settings(creds: Credentials, *, verify_name_on_connect: bool = False,
                 close_link_on_expiration: bool = True) -> dict[str, Any]:
    """The ``transport/link/tls`` block: `creds` on both sides of every link, mTLS on."""
    cert, key, ca = (str(Path(p).resolve()) for p in (creds.cert_path, creds.key_path, creds.ca_path))
    return {
        "root_ca_certificate": ca,
        "listen_private_key": key,
        "listen_certificate": cert,
        "enable_mtls": True,
        "connect_private_key": key,
        "connect_certificate": cert,
        "verify_name_on_connect": bool(verify_name_on_connect),
        "close_link_on_expiration": bool(close_link_on_expiration),
    }


def _check_tls_endpoints(settings: Mapping[str, Any]) -> None:
    for section in ("listen", "connect"):
        eps = (settings.get(section) or {}).get("endpoints") or []
        for ep in eps:
            if not str(ep).startswith("tls/"):
                raise ConfigError(f"{section}/endpoints", f"{ep!r} is not a tls/ endpoint (secure mode)")


def secure_settings(
    settings: dict[str, Any],
    creds: Credentials,
    *,
    swarm: str,
    uav_ids: Iterable[int],
    acl: bool = True,
    verify_name_on_connect: bool = False,
) -> dict[str, Any]:
    """Add mTLS (and, with `acl`, the swarm ACL) to settings from `zenflock.net.zconfig`.

    Raises ConfigError when an endpoint is not ``tls/``. Returns `settings` (modified).
    """
    _check_tls_endpoints(settings)
    _set_path(settings, "transport/link/protocols", ["tls"])
    _set_path(settings, "transport/link/tls", tls_settings(creds, verify_name_on_connect=verify_name_on_connect))
    if acl:
        settings["access_control"] = swarm_acl(swarm, uav_ids)
    return settings


def secure_peer_settings(
    keys_dir: str | Path,
    identity: str,
    *,
    swarm: str,
    uav_ids: Iterable[int],
    listen: Sequence[str] = (DEFAULT_SECURE_PEER_LISTEN,),
    connect: Sequence[str] = (DEFAULT_SECURE_ROUTER_ENDPOINT,),
    acl: bool = True,
    verify_name_on_connect: bool = False,
    **kwargs: Any,
) -> dict[str, Any]:
    """`peer_settings` (same keyword arguments: lease_s, timestamping, retry_max_ms,
    extra) over tls/ with `identity`'s credentials from `keys_dir` and the swarm ACL.
    For a UAV agent (``uav<k>``) and the bridge."""
    creds = credentials(keys_dir, identity)
    s = peer_settings(listen=listen, connect=connect, **kwargs)
    return secure_settings(s, creds, swarm=swarm, uav_ids=uav_ids, acl=acl,
                           verify_name_on_connect=verify_name_on_connect)


def secure_client_settings(
    keys_dir: str | Path,
    identity: str,
    *,
    swarm: str,
    uav_ids: Iterable[int],
    connect: Sequence[str] = (DEFAULT_SECURE_ROUTER_ENDPOINT,),
    acl: bool = True,
    verify_name_on_connect: bool = False,
    **kwargs: Any,
) -> dict[str, Any]:
    """`client_settings` over tls/ as `identity` (``gcs`` or ``observer``) with the ACL."""
    creds = credentials(keys_dir, identity)
    s = client_settings(connect=connect, **kwargs)
    return secure_settings(s, creds, swarm=swarm, uav_ids=uav_ids, acl=acl,
                           verify_name_on_connect=verify_name_on_connect)


def secure_router_settings(
    keys_dir: str | Path,
    *,
    swarm: str,
    uav_ids: Iterable[int],
    listen: Sequence[str] = (DEFAULT_SECURE_ROUTER_ENDPOINT,),
    identity: str = ROUTER,
    acl: bool = True,
    **kwargs: Any,
) -> dict[str, Any]:
    """`router_settings` over tls/ as the ``router`` identity, enforcing the swarm ACL on
    everything the clients send (the router is where client traffic is checked)."""
    creds = credentials(keys_dir, identity)
    s = router_settings(listen=listen, **kwargs)
    return secure_settings(s, creds, swarm=swarm, uav_ids=uav_ids, acl=acl)


# -- counting refusals -----------------------------------------------------------------

_DECISION_RE = re.compile(
    r"(?:Using cached result: )?(?P<zid>[0-9a-f]{4,32})(?: on (?P<subject>\S+))? is unauthorized to "
    r"(?P<action>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)"
)
_THREAD_RE = re.compile(r"ThreadId\((\d+)\)")
_INTERCEPTED = "Msg intercepted!"
_INTERCEPTOR_TARGET = "zenoh::net::routing::interceptor"
_ANSI_RE = re.compile(r"\x1b\[[0-9;]*m")


@dataclasses.dataclass(frozen=True)
class AclDenial:
    """One decision of Zenoh's access control to refuse a message."""

    remote_zid: str
    subject: str  # zenoh's description of the remote (e.g. 'Interface(lo)+CertCommonName(uav3)+...')
    action: str  # "Put", "Query", "Liveliness Token", ...
    flow: str  # "ingress" or "egress"
    key: str


def parse_denial(line: str) -> AclDenial | None:
    """The refusal decision a Zenoh log line reports, or None for any other line."""
    m = _DECISION_RE.search(_ANSI_RE.sub("", line))
    if m is None:
        return None
    return AclDenial(m["zid"], (m["subject"] or "").strip(), m["action"].strip(), m["flow"], m["key"])


class AclDenialCounter:
    """Counts refused messages by (flow, action, key) from Zenoh's log lines; thread-safe.

    A refusal is a denial decision followed by ``Msg intercepted!`` on the same zenoh
    thread (see the module docstring); a drop without a preceding decision is counted
    under action ``"?"``.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: collections.Counter[tuple[str, str, str]] = collections.Counter()
        self._pending: dict[str, AclDenial | None] = {}
        self.last: AclDenial | None = None

    def feed(self, line: str) -> AclDenial | None:
        """Feed one log line; the refusal it completes, if any."""
        text = _ANSI_RE.sub("", line)
        tm = _THREAD_RE.search(text)
        thread = tm.group(1) if tm else ""
        with self._lock:
            if _INTERCEPTED in text:
                d = self._pending.pop(thread, None)
                key = (d.flow, d.action, d.key) if d else ("?", "?", "?")
                self._counts[key] += 1
                if d is not None:
                    self.last = d
                return d
            decision = parse_denial(text)
            if decision is not None:
                self._pending[thread] = decision
            elif " is authorized to " in text:
                self._pending.pop(thread, None)
        return None

    def total(self, *, flow: str | None = None, key_prefix: str = "", action: str | None = None) -> int:
        with self._lock:
            return sum(n for (f, a, k), n in self._counts.items()
                       if (flow is None or f == flow) and (action is None or a == action)
                       and k.startswith(key_prefix))

    def snapshot(self) -> dict[str, int]:
        """``{"<flow> <action> <key>": n}`` (for a Status message or a report)."""
        with self._lock:
            return {f"{f} {a} {k}": n for (f, a, k), n in sorted(self._counts.items())}


class ZenohLogTap:
    """Route this process's fd 1 through a pipe and count Zenoh's ACL refusals in-process.

    zenoh-python's logger (Rust ``tracing``) writes straight to fd 1 (stdout), past
    Python's ``sys.stdout``. The tap replaces fd `fd` with a pipe; a daemon thread feeds
    every line to `counter` and copies it to the original fd, except the interceptor's
    own lines when `swallow_acl_lines` (they are one or two per message at TRACE).
    Start it before the Zenoh logger is initialised
    (``zenoh.init_log_from_env_or(ACL_LOG_FILTER)``); `close()` restores the fd.
    """

    def __init__(self, counter: AclDenialCounter | None = None, *, fd: int = 1,
                 swallow_acl_lines: bool = True) -> None:
        self.counter = counter or AclDenialCounter()
        self.fd = fd
        self.swallow = swallow_acl_lines
        self._saved: int | None = None
        self._reader: threading.Thread | None = None
        self._rfd: int | None = None

    def start(self) -> ZenohLogTap:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        self._saved = os.dup(self.fd)
        rfd, wfd = os.pipe()
        os.dup2(wfd, self.fd)
        os.close(wfd)
        self._rfd = rfd
        self._reader = threading.Thread(target=self._pump, name="zenoh-log-tap", daemon=True)
        self._reader.start()
        return self

    def _handle(self, raw: bytes, out: int) -> None:
        line = raw.decode("utf-8", errors="replace")
        self.counter.feed(line)
        if self.swallow and _INTERCEPTOR_TARGET in line:
            return
        with contextlib.suppress(OSError):
            os.write(out, raw + b"\n")

    def _pump(self) -> None:
        assert self._rfd is not None and self._saved is not None
        out = self._saved
        buf = b""
        while True:
            try:
                chunk = os.read(self._rfd, 65536)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for raw in lines:
                self._handle(raw, out)
        if buf:
            self._handle(buf, out)

    def close(self) -> None:
        """Restore the fd; the lines still in the pipe are counted and forwarded."""
        if self._saved is None:
            return
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os.dup2(self._saved, self.fd)  # closes the pipe's write end (unless zenoh threads hold it)
        if self._reader is not None:
            self._reader.join(timeout=1.0)
        if self._rfd is not None and (self._reader is None or not self._reader.is_alive()):
            with contextlib.suppress(OSError):
                os.close(self._rfd)
        os.close(self._saved)
        self._saved = self._rfd = self._reader = None

    def __enter__(self) -> ZenohLogTap:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()


def lines_counter(lines: Iterable[str]) -> AclDenialCounter:
    """An `AclDenialCounter` fed with `lines` (a captured log file)."""
    c = AclDenialCounter()
    for line in lines:
        c.feed(line)
    return c


@contextlib.contextmanager
def counting_denials() -> Iterator[AclDenialCounter]:
    """``with counting_denials() as c:`` taps stdout for the block (see `ZenohLogTap`)."""
    tap = ZenohLogTap().start()
    try:
        yield tap.counter
    finally:
        tap.close()

