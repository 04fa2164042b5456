"""How a zenflock process opens Zenoh: secure (mutual TLS + access control) unless told not to.

Every process that talks Zenoh (agent, bridge, router, ground station, recorder, replay,
tools) takes the same two options, added by `add_security_args`:

``--keys DIR``   the swarm's key folder made by ``zenflock keys init`` (or one identity's
                 bundle ``DIR/<identity>``, e.g. a container's mounted secret); default
                 ``$ZENFLOCK_KEYS``. The process opens its session as its identity, over
                 ``tls/`` endpoints only, with the swarm's access control list
                 (`zenflock.security.zenoh_secure`), written for the UAVs of the folder's
                 ``swarm.json``.
``--insecure``   plain ``tcp/``, no access control: for debugging. It says so on stderr.

With neither, the process refuses to start (a ConfigError naming ``--keys``): there is no
silent fallback to an open swarm. `NetSecurity` carries the choice and builds the settings;
`NetSecurity.count_refusals` taps Zenoh's log so the node counts what its access control
refused (`zenflock.security.zenoh_secure.ZenohLogTap`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from zenflock import keys
from zenflock.errors import ConfigError
from zenflock.net.zconfig import (
    DEFAULT_PEER_LISTEN,
    DEFAULT_ROUTER_ENDPOINT,
    client_settings,
    peer_settings,
    router_settings,
)
from zenflock.security import pki
from zenflock.security import zenoh_secure as zs

__all__ = ["KEYS_ENV", "NetSecurity", "add_security_args", "check_endpoints", "default_router", "gcs_passphrase",
           "insecure_warning", "mavlink_signing_key",
           "security_report", "swap_scheme"]

KEYS_ENV = "ZENFLOCK_KEYS"


def add_security_args(p: argparse.ArgumentParser) -> None:
    """``--keys DIR`` and ``--insecure`` (see the module docstring)."""
    p.add_argument("--keys", default=os.environ.get(KEYS_ENV) or None, metavar="DIR",
                   help=f"swarm key folder from `zenflock keys init` (default ${KEYS_ENV}): mutual TLS "
                        "and access control on every Zenoh link")
    p.add_argument("--insecure", action="store_true",
                   help="INSECURE, for debugging only: plain tcp/ Zenoh without TLS or access control "
                        "(and unsigned MAVLink where the process has a MAVLink link)")


def check_endpoints(field: str, endpoints: Sequence[str], *, secure: bool) -> list[str]:
    """`endpoints` unchanged, or ConfigError naming `field` when one is of the other mode
    (a tcp/ endpoint in secure mode would silently be an open link)."""
    out = []
    for ep in endpoints:
        scheme = str(ep).partition("/")[0]
        if secure and scheme != "tls":
            raise ConfigError(field, f"{ep!r}: secure mode takes tls/ endpoints only "
                                     f"(use {swap_scheme(str(ep), 'tls')!r}, or --insecure)")
        if not secure and scheme == "tls":
            raise ConfigError(field, f"{ep!r}: a tls/ endpoint needs the swarm's keys (drop --insecure)")
        out.append(str(ep))
    return out


def default_router(*, secure: bool) -> str:
    """The local router endpoint of a mode: ``tls/127.0.0.1:7447`` or ``tcp/...``."""
    return zs.DEFAULT_SECURE_ROUTER_ENDPOINT if secure else DEFAULT_ROUTER_ENDPOINT


def mavlink_signing_key(path: str | None, sec: NetSecurity | None) -> bytes | None:
    """The MAVLink 2 signing key of a process: ``--signing-key-file`` when given, else the
    swarm's ``mavlink.key`` from the key folder (secure mode), else None: unsigned, which
    only ``--insecure`` gives. ConfigError names the option at fault."""
    from zenflock.mav.link import signing_key_from_file

    field = "--signing-key-file"
    if path is None:
        if sec is None or sec.keys_dir is None:
            return None
        try:
            path = str(pki.mavlink_key_path(sec.keys_dir))
        except pki.PkiError as e:
            raise ConfigError("--keys", str(e)) from None
        field = "--keys"
    try:
        return signing_key_from_file(path)
    except ConfigError as e:
        raise ConfigError(field, e.reason) from None


def gcs_passphrase(path: str | None, sec: NetSecurity | None) -> tuple[str, Path] | None:
    """The passphrase of the bridge's GCS MAVLink link and its file: ``--gcs-passphrase-file``
    when given, else the key folder's ``gcs-mavlink.passphrase`` (secure mode), else None:
    unsigned, which only ``--insecure`` gives. The passphrase is the file's text, stripped:
    printable ASCII without spaces (one word, as MAVProxy's `signing key <passphrase>` and
    ~/.mavproxy/signing.keys take it). ConfigError names the option and the file at fault."""
    field = "--gcs-passphrase-file"
    if path is None:
        if sec is None or sec.keys_dir is None:
            return None
        try:
            path = str(pki.gcs_passphrase_path(sec.keys_dir))
        except pki.PkiError as e:
            raise ConfigError("--keys", str(e)) from None
        field = "--keys"
    try:
        text = Path(path).read_bytes().decode("ascii").strip()
    except OSError as exc:
        raise ConfigError(field, f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(field, f"{path}: the GCS passphrase must be ASCII (MAVProxy hashes it as ASCII)") from None
    if not text:
        raise ConfigError(field, f"{path} is empty (delete it and run `zenflock keys init` for a new one)")
    if not text.isprintable() or any(c.isspace() for c in text):
        raise ConfigError(field, f"{path}: the GCS passphrase must be one word of printable ASCII")
    return text, Path(path)


def insecure_warning(what: str) -> str:
    return (f"WARNING: INSECURE ({what}, --insecure): Zenoh without TLS or access control; anyone who "
            "reaches its endpoints can read, impersonate and command this swarm. For debugging only.")


def swap_scheme(endpoint: str, proto: str) -> str:
    """`endpoint` with its ``tcp``/``tls`` scheme replaced by `proto` (other schemes kept)."""
    scheme, sep, rest = endpoint.partition("/")
    return f"{proto}/{rest}" if sep and scheme in ("tcp", "tls") else endpoint


#: the fd-1 taps `NetSecurity.count_refusals` started in this process (fd 1 is per process)
_LOG_TAPS: list[zs.ZenohLogTap] = []


@dataclasses.dataclass(frozen=True)
class NetSecurity:
    """A process's Zenoh security: `keys_dir` None = insecure (plain tcp/, no ACL).

    `swarm`: the swarm id the access control list is written for; `uav_ids`: the UAVs
    with a subject in it (from the keys' ``swarm.json``).
    """

    keys_dir: Path | None
    swarm: str
    uav_ids: tuple[int, ...] = ()

    @classmethod
    def insecure(cls, swarm: str) -> NetSecurity:
        return cls(None, keys.validate_swarm(swarm))

    @classmethod
    def secure(cls, keys_dir: str | Path, swarm: str) -> NetSecurity:
        """Secure settings from `keys_dir`; PkiError when its manifest is missing."""
        return cls(Path(keys_dir), keys.validate_swarm(swarm), pki.swarm_uav_ids(keys_dir))

    @classmethod
    def from_args(cls, ns: argparse.Namespace, *, swarm: str, who: str) -> NetSecurity:
        """From ``--keys``/``--insecure`` (ConfigError naming the option when neither or
        both are given, or the folder is not a key folder); prints the insecure warning
        for `who` (a process name)."""
        keys_dir = getattr(ns, "keys", None)
        insecure = bool(getattr(ns, "insecure", False))
        if insecure and keys_dir and os.environ.get(KEYS_ENV) != keys_dir:
            raise ConfigError("--insecure", "given together with --keys: pick one")
        if insecure:
            print(insecure_warning(who), file=sys.stderr, flush=True)
            return cls.insecure(swarm)
        if not keys_dir:
            raise ConfigError("--keys", "Zenoh is secure by default and needs the swarm's key folder "
                                        f"(make one with `zenflock keys init --out DIR`, or set ${KEYS_ENV}); "
                                        "--insecure runs without TLS and access control, for debugging")
        if not Path(keys_dir).is_dir():
            raise ConfigError("--keys", f"{keys_dir} is not a folder")
        try:
            return cls.secure(keys_dir, swarm)
        except pki.PkiError as e:
            raise ConfigError("--keys", str(e)) from None

    # ------------------------------------------------------------------ endpoints
    @property
    def is_secure(self) -> bool:
        return self.keys_dir is not None

    @property
    def proto(self) -> str:
        """The link protocol of every endpoint: ``tls`` (secure) or ``tcp``."""
        return "tls" if self.is_secure else "tcp"

    @property
    def default_router(self) -> str:
        return default_router(secure=self.is_secure)

    @property
    def default_listen(self) -> str:
        """A peer's own listen endpoint (any free port on loopback)."""
        return zs.DEFAULT_SECURE_PEER_LISTEN if self.is_secure else DEFAULT_PEER_LISTEN

    def check_endpoints(self, field: str, endpoints: Sequence[str]) -> list[str]:
        """`check_endpoints` in this mode."""
        return check_endpoints(field, endpoints, secure=self.is_secure)

    # ------------------------------------------------------------------ settings
    def peer(self, identity: str, *, listen: Sequence[str], connect: Sequence[str], **kw: Any) -> dict[str, Any]:
        """Settings of a peer (a UAV agent ``uav<k>``, the bridge, a probe) as `identity`."""
        if not self.is_secure:
            return peer_settings(listen=listen, connect=connect, **kw)
        return zs.secure_peer_settings(self.keys_dir, identity, swarm=self.swarm, uav_ids=self.uav_ids,
                                       listen=listen, connect=connect, **kw)

    def client(self, identity: str, *, connect: Sequence[str], **kw: Any) -> dict[str, Any]:
        """Settings of a client (``gcs``, ``observer``, ``replay``) as `identity`."""
        if not self.is_secure:
            return client_settings(connect=connect, **kw)
        return zs.secure_client_settings(self.keys_dir, identity, swarm=self.swarm, uav_ids=self.uav_ids,
                                         connect=connect, **kw)

    def router(self, *, listen: Sequence[str], **kw: Any) -> dict[str, Any]:
        """Settings of the router (identity ``router``), enforcing the ACL on its clients."""
        if not self.is_secure:
            return router_settings(listen=listen, **kw)
        return zs.secure_router_settings(self.keys_dir, swarm=self.swarm, uav_ids=self.uav_ids,
                                         listen=listen, **kw)

    def count_refusals(self) -> zs.AclDenialCounter | None:
        """Start counting this process's ACL refusals (secure mode; None otherwise).

        Taps fd 1 (`zs.ZenohLogTap`) and starts Zenoh's logger with
        `zs.ACL_DROP_LOG_FILTER`: one line per refused message, counted under ``"? ? ?"``.
        ``RUST_LOG`` wins over it: ``RUST_LOG=$(python -c 'from zenflock.security.zenoh_secure
        import ACL_LOG_FILTER as f; print(f)')`` counts by flow, action and key, at a price:
        zenoh then logs a decision for every message (measured: a secure lockstep run at 1.9x
        real time instead of 2.9x). Call once, before the session opens.
        """
        if not self.is_secure:
            return None
        import zenoh

        tap = zs.ZenohLogTap().start()
        zenoh.init_log_from_env_or(zs.ACL_DROP_LOG_FILTER)
        _LOG_TAPS.append(tap)
        return tap.counter

    @staticmethod
    def stop_counting() -> None:
        """Stop this process's log taps of `count_refusals` after reading every line still
        in their pipe (call after the session closed, before the final report: under load
        a tap's reader can lag behind the refusals zenoh has already logged)."""
        while _LOG_TAPS:
            _LOG_TAPS.pop().close()


def security_report(sec: NetSecurity | None, counter: zs.AclDenialCounter | None) -> dict[str, Any]:
    """The ``zenoh_security`` block of a process's final report: its mode and what its
    access control refused, by ``"<flow> <action> <key>"``."""
    return {"secure": bool(sec is not None and sec.is_secure),
            "keys": str(sec.keys_dir) if sec is not None and sec.keys_dir is not None else None,
            "acl_refused": counter.total() if counter is not None else None,
            "acl_refusals": counter.snapshot() if counter is not None else {}}
