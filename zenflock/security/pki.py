"""The swarm's public-key infrastructure: one CA per swarm folder, one certificate per identity.

Identities are certificate common names (CN), which is what Zenoh's access control matches
(``access_control/subjects/*/cert_common_names``):

| identity   | who                                                  |
|------------|------------------------------------------------------|
| ``uav<k>`` | the onboard agent of UAV k (MAVLink system id 1..254) |
| ``bridge`` | the sim bridge (the plant; the only writer of sim/**) |
| ``gcs``    | the ground station (the only identity that commands)  |
| ``observer`` | read-only tools: recorder, ``z_sub``, notebooks      |
| ``replay`` | ``zenflock-gcs replay``: writes only into ``<swarm>-replay`` |
| ``router`` | the Zenoh router (a TLS server and a trusted relay)   |

Folder layout written by `init_keys` (private keys 0600, folders 0700)::

    DIR/ca.pem                 swarm CA certificate (public)
    DIR/ca-key.pem             swarm CA private key: never leaves the machine that issues
    DIR/<identity>/cert.pem    the identity's certificate, signed by the CA
    DIR/<identity>/key.pem     its private key (PKCS#8, ECDSA P-256)
    DIR/<identity>/ca.pem      a copy of the CA certificate, so that the one folder
                               DIR/<identity>/ is the complete bundle a process (or a
                               container's mounted secret) needs
    DIR/mavlink.key            the swarm's MAVLink 2 signing key (32 random bytes, 0600),
    DIR/{uav<k>,bridge}/mavlink.key   copied into the bundles of the MAVLink endpoints
    DIR/gcs-mavlink.passphrase the passphrase of the bridge's GCS MAVLink link (random,
    DIR/bridge/gcs-mavlink.passphrase  URL-safe, 256 bits, one line, 0600; kept when
                               present): a GCS signs with sha256(passphrase), which is what
                               MAVProxy's `signing key <passphrase>` uses (it cannot load
                               a raw key such as mavlink.key); copied into the bridge's bundle
    DIR/swarm.json             the manifest: ``{"uav_ids": [...]}``, every UAV identity
    DIR/<identity>/swarm.json  issued in DIR (public; the access control lists of every
                               node are written from it, see `swarm_uav_ids`)

Certificates: ECDSA P-256 / SHA-256, X.509 v3; leaves carry CN = identity, SANs (the
identity as a DNS name, ``localhost``, 127.0.0.1, ::1 and any extra names given), EKU
serverAuth + clientAuth (every peer is TLS server and client), CA:FALSE. The CA has
CA:TRUE, pathlen 0. `init_keys` is idempotent: a CA or leaf that is still valid (parses,
key matches, leaf signed by this CA, CN right, not expiring within `renew_before_days`)
is kept; anything else is (re)issued, and a new CA re-issues every leaf.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import ipaddress
import json
import os
import re
import secrets
from collections.abc import Iterable, Sequence
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from zenflock.errors import ZenflockError
from zenflock.keys import validate_uav_id

__all__ = [
    "BRIDGE",
    "GCS",
    "OBSERVER",
    "REPLAY",
    "ROLES",
    "ROUTER",
    "Credentials",
    "InitReport",
    "PkiError",
    "check_credentials",
    "credentials",
    "gcs_passphrase_path",
    "identities_for",
    "init_keys",
    "mavlink_key_path",
    "parse_identity",
    "swarm_uav_ids",
    "uav_identity",
]

BRIDGE = "bridge"
GCS = "gcs"
OBSERVER = "observer"
ROUTER = "router"
REPLAY = "replay"
#: Identities that are not UAVs, in the order `init_keys` issues them.
ROLES: tuple[str, ...] = (BRIDGE, GCS, OBSERVER, REPLAY, ROUTER)
MANIFEST = "swarm.json"
MAVLINK_KEY = "mavlink.key"
#: the GCS link's signing passphrase (sim_bridge.gcs_link: key = sha256(passphrase))
GCS_PASSPHRASE = "gcs-mavlink.passphrase"
#: bytes of randomness in a new GCS passphrase (token_urlsafe: 43 characters; never 32,
#: which `zenflock.mav.link.signing_key_from_file` would take for a raw key)
GCS_PASSPHRASE_BYTES = 32

CA_CERT = "ca.pem"
CA_KEY = "ca-key.pem"
CERT = "cert.pem"
KEY = "key.pem"

_UAV_RE = re.compile(r"uav([1-9][0-9]{0,2})")


class PkiError(ZenflockError, ValueError):
    """Key material is missing, malformed, expired or not issued by the swarm's CA."""


def uav_identity(uav_id: int) -> str:
    """The identity (certificate CN) of UAV `uav_id`: ``uav<k>``."""
    return f"uav{validate_uav_id(uav_id)}"


def parse_identity(identity: str) -> tuple[str, int | None]:
    """``("uav", k)`` for ``uav<k>``, ``(role, None)`` for a role; PkiError otherwise."""
    m = _UAV_RE.fullmatch(identity) if isinstance(identity, str) else None
    if m is not None:
        uid = int(m.group(1))
        if 1 <= uid <= 254:
            return "uav", uid
    if identity in ROLES:
        return identity, None
    raise PkiError(f"unknown identity {identity!r} (expected uav1..uav254 or one of {', '.join(ROLES)})")


def identities_for(uav_ids: Iterable[int]) -> list[str]:
    """Every identity of a swarm with these UAVs: ``uav<k>`` (sorted) then the roles."""
    ids = sorted({validate_uav_id(u) for u in uav_ids})
    return [uav_identity(u) for u in ids] + list(ROLES)


@dataclasses.dataclass(frozen=True)
class Credentials:
    """Paths of one identity's TLS material (what the Zenoh TLS settings point at)."""

    identity: str
    cert_path: Path
    key_path: Path
    ca_path: Path


def credentials(keys_dir: str | Path, identity: str) -> Credentials:
    """The credentials of `identity` in a folder made by `init_keys`.

    `keys_dir` is either the swarm folder (``DIR``, holding ``DIR/<identity>/``) or the
    identity's own bundle folder (``DIR/<identity>``, e.g. a container's secret mount).
    Raises PkiError naming the missing file.
    """
    parse_identity(identity)
    base = Path(keys_dir)
    folder = base if (base / CERT).is_file() and not (base / identity).is_dir() else base / identity
    creds = Credentials(identity, folder / CERT, folder / KEY, folder / CA_CERT)
    for p in (creds.cert_path, creds.key_path, creds.ca_path):
        if not p.is_file():
            raise PkiError(f"{identity}: missing {p} (run `zenflock keys init --out {base}`)")
    return creds


@dataclasses.dataclass
class InitReport:
    """What `init_keys` did: identities issued now, identities kept as they were."""

    out_dir: Path
    ca_created: bool
    created: list[str] = dataclasses.field(default_factory=list)
    kept: list[str] = dataclasses.field(default_factory=list)
    permissions_fixed: list[str] = dataclasses.field(default_factory=list)
    mavlink_key_created: bool = False
    gcs_passphrase_created: bool = False


# -- helpers ------------------------------------------------------------------------------


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_private(path: Path, data: bytes) -> None:
    """Write `data` to `path` with mode 0600 from the first byte on (atomic replace)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _write_public(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def _mkdir_private(path: Path) -> None:
    path.mkdir(parents=True, exist_ok=True)
    os.chmod(path, 0o700)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _load_key(path: Path) -> ec.EllipticCurvePrivateKey:
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise PkiError(f"{path}: not a readable unencrypted PEM private key ({exc})") from exc
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise PkiError(f"{path}: expected an EC private key, got {type(key).__name__}")
    return key


def _load_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise PkiError(f"{path}: not a readable PEM certificate ({exc})") from exc


def _common_name(cert: x509.Certificate) -> str | None:
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else None


def _same_key(cert: x509.Certificate, key: ec.EllipticCurvePrivateKey) -> bool:
    fmt = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    return cert.public_key().public_bytes(*fmt) == key.public_key().public_bytes(*fmt)


def _check_time(cert: x509.Certificate, what: str, now: dt.datetime, renew_before: dt.timedelta) -> None:
    if cert.not_valid_before_utc > now:
        raise PkiError(f"{what}: not valid before {cert.not_valid_before_utc.isoformat()}")
    if cert.not_valid_after_utc - renew_before <= now:
        raise PkiError(f"{what}: expires {cert.not_valid_after_utc.isoformat()} (or within the renewal margin)")


def _verify_signed_by(cert: x509.Certificate, ca: x509.Certificate, what: str) -> None:
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature) as exc:
        raise PkiError(f"{what}: not issued by this swarm's CA ({exc})") from exc


# -- issuing ------------------------------------------------------------------------------


def _issue_ca(*, name: str, days: int, now: dt.datetime) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([
        x509.NameAttribute(NameOID.ORGANIZATION_NAME, "zenflock"),
        x509.NameAttribute(NameOID.COMMON_NAME, name),
    ])
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def _issue_leaf(
    identity: str,
    *,
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    days: int,
    now: dt.datetime,
    extra_dns: Sequence[str],
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    dns = list(dict.fromkeys([identity, "localhost", *extra_dns]))
    sans: list[x509.GeneralName] = [x509.DNSName(d) for d in dns]
    sans += [x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.IPAddress(ipaddress.ip_address("::1"))]
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "zenflock"),
            x509.NameAttribute(NameOID.COMMON_NAME, identity),
        ]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


def check_credentials(
    creds: Credentials, *, now: dt.datetime | None = None, renew_before_days: float = 0.0
) -> x509.Certificate:
    """Check one identity's bundle; return its certificate, or raise PkiError saying why.

    Checks: files parse, the key matches the certificate, CN == identity, the certificate
    is signed by the bundle's CA, both are inside their validity (minus the margin).
    """
    now = now or _now()
    margin = dt.timedelta(days=renew_before_days)
    ca = _load_cert(creds.ca_path)
    cert = _load_cert(creds.cert_path)
    key = _load_key(creds.key_path)
    what = f"{creds.identity} ({creds.cert_path})"
    if _common_name(cert) != creds.identity:
        raise PkiError(f"{what}: CN is {_common_name(cert)!r}, not {creds.identity!r}")
    if not _same_key(cert, key):
        raise PkiError(f"{what}: {creds.key_path} is not the key of this certificate")
    _verify_signed_by(cert, ca, what)
    _check_time(ca, f"CA {creds.ca_path}", now, margin)
    _check_time(cert, what, now, margin)
    return cert


def _ca_usable(out: Path, now: dt.datetime, margin: dt.timedelta) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey] | None:
    ca_path, key_path = out / CA_CERT, out / CA_KEY
    if not (ca_path.is_file() and key_path.is_file()):
        return None
    try:
        cert, key = _load_cert(ca_path), _load_key(key_path)
        bc = cert.extensions.get_extension_for_class(x509.BasicConstraints).value
        if not bc.ca or not _same_key(cert, key):
            return None
        _verify_signed_by(cert, cert, "CA")
        _check_time(cert, "CA", now, margin)
    except (PkiError, x509.ExtensionNotFound):
        return None
    return cert, key


def _fix_mode(path: Path, mode: int) -> bool:
    if path.exists() and (path.stat().st_mode & 0o777) != mode:
        os.chmod(path, mode)
        return True
    return False


def init_keys(
    out_dir: str | Path,
    *,
    uav_ids: Iterable[int],
    extra_dns: Sequence[str] = (),
    ca_days: int = 3650,
    leaf_days: int = 365,
    renew_before_days: float = 7.0,
    now: dt.datetime | None = None,
) -> InitReport:
    """Create (or complete) the swarm's key folder `out_dir`; idempotent.

    `uav_ids`: the UAVs to issue ``uav<k>`` for (the roles bridge, gcs, observer, router
    are always issued). `extra_dns`: further DNS SANs on every leaf (container host names).
    Valid material is kept (see the module docstring); private keys are left or made 0600.
    """
    if ca_days <= 0 or leaf_days <= 0:
        raise PkiError("validity days must be > 0")
    now = now or _now()
    margin = dt.timedelta(days=renew_before_days)
    out = Path(out_dir)
    _mkdir_private(out)
    identities = identities_for(uav_ids)

    usable = _ca_usable(out, now, margin)
    report = InitReport(out_dir=out, ca_created=usable is None)
    if usable is None:
        ca_cert, ca_key = _issue_ca(name=f"zenflock swarm CA {out.resolve().name}", days=ca_days, now=now)
        _write_private(out / CA_KEY, _key_pem(ca_key))
        _write_public(out / CA_CERT, _cert_pem(ca_cert))
    else:
        ca_cert, ca_key = usable
        if _fix_mode(out / CA_KEY, 0o600):
            report.permissions_fixed.append(str(out / CA_KEY))
    ca_pem = _cert_pem(ca_cert)

    for identity in identities:
        folder = out / identity
        creds = Credentials(identity, folder / CERT, folder / KEY, folder / CA_CERT)
        keep = False
        if not report.ca_created and creds.cert_path.is_file() and creds.key_path.is_file():
            try:
                cert = _load_cert(creds.cert_path)
                _verify_signed_by(cert, ca_cert, identity)
                check_credentials(
                    dataclasses.replace(creds, ca_path=out / CA_CERT), now=now,
                    renew_before_days=renew_before_days,
                )
                keep = True
            except PkiError:
                keep = False
        _mkdir_private(folder)
        if keep:
            if _fix_mode(creds.key_path, 0o600):
                report.permissions_fixed.append(str(creds.key_path))
            if not creds.ca_path.is_file() or creds.ca_path.read_bytes() != ca_pem:
                _write_public(creds.ca_path, ca_pem)
            report.kept.append(identity)
            continue
        cert, key = _issue_leaf(identity, ca_cert=ca_cert, ca_key=ca_key, days=leaf_days, now=now, extra_dns=extra_dns)
        _write_private(creds.key_path, _key_pem(key))
        _write_public(creds.cert_path, _cert_pem(cert))
        _write_public(creds.ca_path, ca_pem)
        report.created.append(identity)
    _write_manifest(out)
    _write_mavlink_key(out, report)
    _write_gcs_passphrase(out, report)
    return report


def _write_mavlink_key(out: Path, report: InitReport) -> None:
    """DIR/mavlink.key (kept when it holds 32 bytes) and its copies in the MAVLink bundles."""
    path = out / MAVLINK_KEY
    if not path.is_file() or path.stat().st_size != 32:
        _write_private(path, os.urandom(32))
        report.mavlink_key_created = True
    elif _fix_mode(path, 0o600):
        report.permissions_fixed.append(str(path))
    key = path.read_bytes()
    for folder in out.iterdir():
        if folder.is_dir() and (folder.name == BRIDGE or _UAV_RE.fullmatch(folder.name)):
            copy = folder / MAVLINK_KEY
            if not copy.is_file() or copy.read_bytes() != key:
                _write_private(copy, key)


def _write_gcs_passphrase(out: Path, report: InitReport) -> None:
    """DIR/gcs-mavlink.passphrase (kept when present and not blank: the user may have put
    the passphrase of an existing GCS setup there) and its copy in the bridge's bundle."""
    path = out / GCS_PASSPHRASE
    if not path.is_file() or not path.read_bytes().strip():
        _write_private(path, (secrets.token_urlsafe(GCS_PASSPHRASE_BYTES) + "\n").encode("ascii"))
        report.gcs_passphrase_created = True
    elif _fix_mode(path, 0o600):
        report.permissions_fixed.append(str(path))
    data = path.read_bytes()
    copy = out / BRIDGE / GCS_PASSPHRASE
    if (out / BRIDGE).is_dir() and (not copy.is_file() or copy.read_bytes() != data):
        _write_private(copy, data)
    elif _fix_mode(copy, 0o600):
        report.permissions_fixed.append(str(copy))


def gcs_passphrase_path(keys_dir: str | Path) -> Path:
    """The GCS link's passphrase file in a swarm folder or the bridge's bundle (PkiError
    naming it, and how to make it, when it is not there)."""
    base = Path(keys_dir)
    path = base / GCS_PASSPHRASE
    if not path.is_file():
        if (base / CERT).is_file():  # one identity's bundle: the swarm folder is elsewhere
            how = (f"run `zenflock keys init --out DIR` on the swarm key folder DIR of this bundle: it writes "
                   f"DIR/{GCS_PASSPHRASE} and copies it into DIR/{BRIDGE}/")
        else:
            how = f"run `zenflock keys init --out {base}` to add it"
        raise PkiError(f"missing {path}: the GCS MAVLink link is signed in secure mode ({how}; "
                       "or --insecure)")
    return path


def mavlink_key_path(keys_dir: str | Path) -> Path:
    """The swarm's MAVLink signing key in a swarm folder or a UAV/bridge bundle (PkiError
    when it is not there)."""
    path = Path(keys_dir) / MAVLINK_KEY
    if not path.is_file():
        raise PkiError(f"missing {path} (run `zenflock keys init --out {keys_dir}`)")
    return path


def _write_manifest(out: Path) -> None:
    """DIR/swarm.json and a copy in every identity folder: the UAVs issued in DIR."""
    uav_ids = sorted(int(m.group(1)) for p in out.iterdir()
                     if p.is_dir() and (m := _UAV_RE.fullmatch(p.name)) and (p / CERT).is_file())
    data = (json.dumps({"uav_ids": uav_ids}) + "\n").encode()
    for folder in [out, *(p for p in out.iterdir() if p.is_dir() and (p / CERT).is_file())]:
        path = folder / MANIFEST
        if not path.is_file() or path.read_bytes() != data:
            _write_public(path, data)


def swarm_uav_ids(keys_dir: str | Path) -> tuple[int, ...]:
    """The UAV ids of the swarm whose keys are in `keys_dir` (a swarm folder or one
    identity's bundle): its ``swarm.json``. Every node writes its access control list for
    these UAVs (a UAV certificate not listed there gets no rights). PkiError when the
    manifest is missing or malformed."""
    path = Path(keys_dir) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        ids = data["uav_ids"]
        if not isinstance(ids, list) or not ids:
            raise TypeError("uav_ids must be a non-empty list")
        return tuple(sorted({validate_uav_id(u) for u in ids}))
    except FileNotFoundError:
        raise PkiError(f"missing {path} (run `zenflock keys init --out {keys_dir}`)") from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise PkiError(f"{path}: not a swarm manifest ({e})") from None
