"""Mutual TLS between the routers: zenoh 1.10's own TLS, certificates of ballcatch.security."""

from __future__ import annotations

import ipaddress
import json
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from ballcatch.security import Pki, generate
from services.netutil import free_port
from tests.deploy.lab import open_client, open_router, wait


def _cert(folder: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate((folder / "router-cert.pem").read_bytes())


def test_router_certificates_name_the_host_and_come_from_the_ca(tmp_path: Path):
    """CN router-<role>; valid for localhost, 127.0.0.1 and the lab address; CA-signed."""
    folders = generate(tmp_path / "s", addresses={"control-pc": ("10.0.0.2",)})
    ca = x509.load_pem_x509_certificate((folders["control-pc"] / "ca.pem").read_bytes())
    for role, folder in folders.items():
        cert = _cert(folder)
        cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value
        assert cn == f"router-{role}"
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        ips = san.get_values_for_type(x509.IPAddress)
        assert ipaddress.ip_address("127.0.0.1") in ips
        if role == "control-pc":
            assert ipaddress.ip_address("10.0.0.2") in ips
        pub = ca.public_key()
        assert isinstance(pub, ec.EllipticCurvePublicKey)
        cert.verify_directly_issued_by(ca)


def _tls_client(endpoint: str, ca: Path, cert: tuple[Path, Path] | None) -> zenoh.Session:
    tls: dict[str, object] = {"root_ca_certificate": str(ca)}
    if cert is not None:
        tls |= {"connect_certificate": str(cert[0]), "connect_private_key": str(cert[1])}
    conf = {"mode": "client", "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": tls}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def test_routers_link_over_mutual_tls_and_refuse_a_client_without_a_lab_certificate(
        tmp_path: Path):
    """The routers link over tls/127.0.0.1; a session without a lab certificate is refused.

    Both routers' certificates are checked, and a ball crosses the link; a session with
    no certificate, or with one signed by another CA, is refused on that listener.
    """
    folders = generate(tmp_path / "s")
    c_tcp, c_tls, v_tcp = (free_port() for _ in range(3))
    lab = f"tls/127.0.0.1:{c_tls}"
    control = open_router(folders["control-pc"], [f"tcp/127.0.0.1:{c_tcp}", lab])
    vision = open_router(folders["vision-pc"], [f"tcp/127.0.0.1:{v_tcp}"], [lab])
    sessions: list[zenoh.Session] = []
    try:
        assert wait(lambda: len(list(vision.info.routers_zid())) == 1)
        est = open_client(folders["control-pc"], "estimator", f"tcp/127.0.0.1:{c_tcp}")
        vis = open_client(folders["vision-pc"], "vision", f"tcp/127.0.0.1:{v_tcp}")
        sessions += [est, vis]
        got: list[bytes] = []
        sub = est.declare_subscriber("bc/tls/vision/ball", lambda s: got.append(
            s.payload.to_bytes()))
        assert wait(lambda: vis.put("bc/tls/vision/ball", b"ball") or bool(got))
        sub.undeclare()
        ca = folders["control-pc"] / "ca.pem"
        with pytest.raises(zenoh.ZError):
            _tls_client(lab, ca, None)
        other = Pki.fresh(["vision-pc"], {})
        (tmp_path / "o-cert.pem").write_bytes(other.certs["vision-pc"][0])
        (tmp_path / "o-key.pem").write_bytes(other.certs["vision-pc"][1])
        with pytest.raises(zenoh.ZError):
            _tls_client(lab, ca, (tmp_path / "o-cert.pem", tmp_path / "o-key.pem"))
    finally:
        for s in sessions:
            s.close()
        vision.close()
        control.close()
