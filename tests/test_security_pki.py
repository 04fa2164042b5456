"""Swarm CA and per-identity certificates: layout, permissions, chain, idempotence, CLI."""

from __future__ import annotations

import argparse
import datetime as dt
import os
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from zenflock.errors import ConfigError
from zenflock.security import pki
from zenflock.security.cli import add_parser, parse_uav_list


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def snapshot(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*.pem"))}


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="zenflock")
    add_parser(parser.add_subparsers(dest="command", required=True))
    ns = parser.parse_args(list(argv))
    return int(ns.func(ns))


def test_init_lays_out_one_bundle_per_identity(tmp_path: Path) -> None:
    # GIVEN an empty folder WHEN keys are initialised for UAVs 1..3
    out = tmp_path / "keys"
    report = pki.init_keys(out, uav_ids=[3, 1, 2])
    # THEN a CA and one bundle per identity, in a fixed order
    assert report.ca_created and report.kept == []
    assert report.created == ["uav1", "uav2", "uav3", "bridge", "gcs", "observer", "replay", "router"]
    assert report.mavlink_key_created
    assert mode(out) == 0o700 and mode(out / "ca-key.pem") == 0o600
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for ident in report.created:
        creds = pki.credentials(out, ident)
        # AND private keys are 0600, certificates CN = identity, issued by the CA
        assert mode(creds.key_path) == 0o600 and mode(creds.cert_path.parent) == 0o700
        cert = pki.check_credentials(creds)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == ident
        cert.verify_directly_issued_by(ca)
        assert creds.ca_path.read_bytes() == (out / "ca.pem").read_bytes()
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert {ident, "localhost"} <= set(sans.get_values_for_type(x509.DNSName))
    # AND an identity's own folder is a complete bundle (what a container mounts)
    assert pki.credentials(out / "uav2", "uav2").cert_path == out / "uav2" / "cert.pem"


def test_init_is_idempotent_and_completes(tmp_path: Path) -> None:
    # GIVEN initialised keys
    out = tmp_path / "keys"
    pki.init_keys(out, uav_ids=[1, 2])
    before = snapshot(out)
    # WHEN run again THEN every file is kept byte for byte
    again = pki.init_keys(out, uav_ids=[1, 2])
    assert not again.ca_created and again.created == [] and snapshot(out) == before
    # WHEN a UAV is added THEN only it is issued
    more = pki.init_keys(out, uav_ids=[1, 2, 5])
    assert more.created == ["uav5"] and {k: v for k, v in snapshot(out).items() if k in before} == before
    # WHEN a key got loose permissions THEN it is kept and made 0600 again
    os.chmod(out / "uav1" / "key.pem", 0o644)
    fixed = pki.init_keys(out, uav_ids=[1, 2, 5])
    assert fixed.created == [] and mode(out / "uav1" / "key.pem") == 0o600
    assert str(out / "uav1" / "key.pem") in fixed.permissions_fixed


def test_invalid_material_is_reissued(tmp_path: Path) -> None:
    # GIVEN initialised keys, then uav1's certificate swapped for uav2's and bridge's key corrupted
    out = tmp_path / "keys"
    pki.init_keys(out, uav_ids=[1, 2])
    (out / "uav1" / "cert.pem").write_bytes((out / "uav2" / "cert.pem").read_bytes())
    (out / "bridge" / "key.pem").write_text("not a key")
    with pytest.raises(pki.PkiError, match="CN"):
        pki.check_credentials(pki.credentials(out, "uav1"))
    # WHEN initialised again THEN those two are reissued and valid, the rest kept
    report = pki.init_keys(out, uav_ids=[1, 2])
    assert sorted(report.created) == ["bridge", "uav1"]
    for ident in ("uav1", "bridge"):
        pki.check_credentials(pki.credentials(out, ident))
    # WHEN the leaves expire (a year on) THEN they are reissued under the same CA
    later = dt.datetime.now(dt.UTC) + dt.timedelta(days=400)
    aged = pki.init_keys(out, uav_ids=[1, 2], now=later)
    assert not aged.ca_created and len(aged.created) == 7
    # WHEN the CA is replaced THEN every leaf is reissued under the new one
    (out / "ca-key.pem").unlink()
    fresh = pki.init_keys(out, uav_ids=[1, 2])
    assert fresh.ca_created and len(fresh.created) == 7
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    x509.load_pem_x509_certificate((out / "gcs" / "cert.pem").read_bytes()).verify_directly_issued_by(ca)


def test_foreign_certificate_is_refused(tmp_path: Path) -> None:
    # GIVEN two swarms' key folders WHEN a bundle mixes one's CA with the other's certificate
    a, b = tmp_path / "a", tmp_path / "b"
    pki.init_keys(a, uav_ids=[1])
    pki.init_keys(b, uav_ids=[1])
    creds = pki.credentials(a, "uav1")
    mixed = pki.Credentials("uav1", b / "uav1" / "cert.pem", b / "uav1" / "key.pem", creds.ca_path)
    # THEN the check says it is not issued by this CA
    with pytest.raises(pki.PkiError, match="not issued by this swarm's CA"):
        pki.check_credentials(mixed)


def test_identities_and_missing_files(tmp_path: Path) -> None:
    assert pki.uav_identity(7) == "uav7" and pki.parse_identity("uav254") == ("uav", 254)
    for bad in ("uav0", "uav255", "uav07", "UAV1", "admin", ""):
        with pytest.raises(pki.PkiError):
            pki.parse_identity(bad)
    with pytest.raises(pki.PkiError, match="zenflock keys init"):
        pki.credentials(tmp_path, "gcs")


def test_cli_init_from_uav_list_and_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # GIVEN `zenflock keys init --out DIR --uavs 1-3,5` WHEN run twice
    out = tmp_path / "k"
    assert run_cli("keys", "init", "--out", str(out), "--uavs", "1-3,5") == 0
    first = capsys.readouterr().out
    assert "CA created" in first and "created uav5" in first
    assert run_cli("keys", "init", "--out", str(out), "--uavs", "1-3,5") == 0
    second = capsys.readouterr().out
    # THEN the second run keeps everything
    assert "CA kept" in second and "created" not in second.replace("CA created", "")
    # AND --scenario takes the scenario's UAVs
    out2 = tmp_path / "k2"
    assert run_cli("keys", "init", "--out", str(out2), "--scenario", "default") == 0
    assert {p.name for p in out2.iterdir() if p.is_dir()} >= {"uav1", "uav2", "uav3", "gcs", "router"}


def test_cli_uav_list_errors_name_the_option() -> None:
    assert parse_uav_list("3,1,2,2") == [1, 2, 3] and parse_uav_list("1-3, 7") == [1, 2, 3, 7]
    for bad in ("", "a", "0", "255", "5-3", "1,,x"):
        with pytest.raises(ConfigError, match="--uavs"):
            parse_uav_list(bad)
