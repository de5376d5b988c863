"""Session configuration (protocol/session.py): endpoints judged by the address they resolve to, the modes,
mutual TLS, the link lease and the roles' access control; the lab's certificates (tools/certs.py); the
server's network flags."""

from __future__ import annotations

import logging
import socket
import stat

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from vilc.protocol import session
from vilc.protocol.keys import Keys
from vilc.server import daemon
from vilc.server.errors import ConfigError
from vilc.tools import certs


def fake_dns(monkeypatch, table: dict[str, list[str]]) -> None:
    """Resolve the names in ``table`` to the given addresses; other names as usual."""
    real = socket.getaddrinfo

    def getaddrinfo(host, port, *args, **kw):
        if host in table:
            return [(socket.AF_INET6 if ":" in a else socket.AF_INET, socket.SOCK_STREAM, 6, "", (a, 0))
                    for a in table[host]]
        return real(host, port, *args, **kw)

    monkeypatch.setattr(socket, "getaddrinfo", getaddrinfo)


# --------------------------------------------------------------------------- endpoints
@pytest.mark.parametrize("endpoint, proto, host, port", [
    ("tcp/127.0.0.1:7447", "tcp", "127.0.0.1", 7447),
    ("tcp/localhost:7447", "tcp", "localhost", 7447),
    ("tcp/[::1]:7447", "tcp", "::1", 7447),
    ("tls/controlpc.lab:7448?rel=1#iface=eth0", "tls", "controlpc.lab", 7448),
    ("unixsock-stream//tmp/vilc.sock", "unixsock-stream", "/tmp/vilc.sock", 0),
])
def test_locators_are_parsed(endpoint, proto, host, port):
    loc = session.parse_locator(endpoint)
    assert (loc.proto, loc.host, loc.port) == (proto, host, port)


@pytest.mark.parametrize("endpoint, why", [
    ("127.0.0.1:7447", "not a Zenoh locator"), ("tcp/127.0.0.1", "no port"), ("tcp/127.0.0.1:70000", "port"),
    ("tcp/[::1]7447", "IPv6"), ("tcp/:7447", "no host"), (7447, "not a Zenoh locator"),
])
def test_malformed_locators_are_refused(endpoint, why):
    with pytest.raises(ValueError, match=why):
        session.parse_locator(endpoint)


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "tcp/127.0.0.2:7447", "tcp/localhost:7447",
                                      "tcp/[::1]:7447", "unixsock-stream//tmp/vilc.sock"])
def test_loopback_spellings_pass(endpoint):
    assert session.is_loopback(endpoint)
    assert session.check_endpoint(endpoint) == endpoint


def test_a_name_that_only_looks_loopback_is_judged_by_what_it_resolves_to(monkeypatch):
    # the old check was a string prefix: "tcp/127." let this one through
    fake_dns(monkeypatch, {"127.attacker.example": ["203.0.113.7"]})
    assert not session.is_loopback("tcp/127.attacker.example:7447")
    with pytest.raises(ValueError, match=r"not on the loopback interface \(it resolves to 203.0.113.7\)"):
        session.check_endpoint("tcp/127.attacker.example:7447")


def test_a_name_with_one_address_off_the_loopback_is_not_loopback(monkeypatch):
    fake_dns(monkeypatch, {"mixed.example": ["127.0.0.1", "192.0.2.1"]})
    assert not session.is_loopback("tcp/mixed.example:7447")


def test_a_name_that_does_not_resolve_is_refused(monkeypatch):
    def fail(*a, **kw):
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", fail)
    with pytest.raises(ValueError, match="does not resolve"):
        session.check_endpoint("tcp/127.attacker.example:7447")


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/10.0.0.2:7447",
                                      "tcp/192.168.1.20:7447", "udp/172.16.0.3:7447"])
def test_every_other_address_needs_tls_or_the_insecure_opt_in(endpoint, caplog):
    with pytest.raises(ValueError, match="not on the loopback interface.*not encrypted.*--insecure"):
        session.check_endpoint(endpoint)
    with pytest.raises(ValueError, match="not encrypted"):  # certificates do not make tcp/ safe
        session.check_endpoint(endpoint, secured=True)
    with caplog.at_level(logging.WARNING, logger="vilc.session"):
        assert session.check_endpoint(endpoint, insecure=True) == endpoint
    assert "INSECURE" in caplog.text and endpoint in caplog.text


def test_tls_and_quic_off_the_loopback_need_certificates():
    with pytest.raises(ValueError, match="needs the lab's certificates"):
        session.check_endpoint("tls/10.0.0.1:7447")
    assert session.check_endpoint("tls/10.0.0.1:7447", secured=True) == "tls/10.0.0.1:7447"
    assert session.check_endpoint("quic/10.0.0.1:7447", secured=True) == "quic/10.0.0.1:7447"


def test_vilc_allow_remote_still_opts_in_with_a_warning(monkeypatch, caplog):
    with pytest.raises(ValueError):
        session.session_config(connect=["tcp/10.0.0.2:7447"])
    monkeypatch.setenv("VILC_ALLOW_REMOTE", "1")
    with caplog.at_level(logging.WARNING, logger="vilc.session"):
        conf = session.session_config(connect=["tcp/10.0.0.2:7447"])
    assert conf["connect"]["endpoints"] == ["tcp/10.0.0.2:7447"] and "INSECURE" in caplog.text


# --------------------------------------------------------------------------- configurations
@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lab")
    certs.make_server(folder, ["10.0.0.1", "controlpc.lab"])
    certs.make_client(folder, "commander", "alice")
    certs.make_client(folder, "viewer", "bob")
    return folder


def test_the_loopback_default_is_an_unchanged_peer():
    conf = session.session_config(listen=["tcp/127.0.0.1:7447"])
    assert conf["mode"] == "peer"
    assert conf["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    assert "lease" not in conf["transport"]["link"]["tx"] and "tls" not in conf["transport"]["link"]
    assert "access_control" not in conf and "timeout_ms" not in conf["connect"]


def test_a_workstation_is_a_client_with_mutual_tls_a_short_lease_and_a_bounded_open(lab):
    tls = session.TlsFiles.from_dir(lab / "commander-alice")
    conf = session.session_config(connect=["tls/10.0.0.1:7447"], tls=tls)
    assert conf["mode"] == "client"
    assert conf["transport"]["link"]["tx"]["lease"] == 1000 and conf["transport"]["link"]["tx"]["keep_alive"] == 4
    assert conf["connect"]["timeout_ms"] == 1500 and conf["connect"]["exit_on_failure"] is True
    assert conf["transport"]["unicast"]["open_timeout"] == 1500
    t = conf["transport"]["link"]["tls"]
    assert t["enable_mtls"] is True and t["verify_name_on_connect"] is True
    assert t["connect_certificate"].endswith("commander-alice/cert.pem")
    assert t["root_ca_certificate"].endswith("commander-alice/ca.pem") and "listen_certificate" not in t
    assert session.session_config(connect=["tls/10.0.0.1:7447"], tls=tls, link_lease_ms=500)[
        "transport"]["link"]["tx"]["lease"] == 500
    with pytest.raises(ValueError, match="link_lease_ms"):
        session.session_config(connect=["tls/10.0.0.1:7447"], tls=tls, link_lease_ms=10)
    assert session.session_config(connect=["tls/127.0.0.1:7447"], tls=tls)["mode"] == "client"  # a router's TLS side
    assert session.session_config(connect=["tcp/127.0.0.1:7447"])["mode"] == "peer"
    with pytest.raises(ValueError, match="does not listen"):
        session.session_config(listen=["tcp/127.0.0.1:7447"], mode="client")


def test_the_router_has_default_deny_access_control(lab):
    tls = session.TlsFiles.from_dir(lab / "server")
    conf = session.session_config(listen=["tcp/127.0.0.1:7447", "tls/10.0.0.1:7447"], mode="router", tls=tls,
                                  robot="panda")
    assert conf["mode"] == "router" and conf["access_control"]["default_permission"] == "deny"
    assert conf["access_control"]["enabled"] is True
    t = conf["transport"]["link"]["tls"]
    assert t["listen_certificate"].endswith("server/cert.pem") and t["enable_mtls"] is True
    with pytest.raises(ValueError, match="robot"):
        session.session_config(listen=["tls/10.0.0.1:7447"], mode="router", tls=tls)


def _allowed(acl: dict, subject: str, flow: str, message: str, key: str) -> bool:
    """Whether ``subject`` may send/receive ``message`` on exactly ``key`` (literal keys and a trailing /**)."""
    policy = next(p for p in acl["policies"] if subject in p["subjects"])
    rules = {r["id"]: r for r in acl["rules"]}
    for rid in policy["rules"]:
        r = rules[rid]
        if flow in r["flows"] and message in r["messages"]:
            for k in r["key_exprs"]:
                if k == key or k == "**" or (k.endswith("/**") and key.startswith(k[:-2])):
                    return True
    return False


def test_viewers_read_and_only_commanders_command():
    acl = session.access_control("panda")
    k = Keys("panda")
    assert {s["id"]: s.get("cert_common_names") for s in acl["subjects"]} == {
        "local": None, "viewer": ["vilc-viewer"], "commander": ["vilc-commander"]}
    for who in ("viewer", "commander"):
        assert _allowed(acl, who, "ingress", "declare_subscriber", k.state)
        assert _allowed(acl, who, "egress", "put", k.status)
        assert _allowed(acl, who, "ingress", "query", k.history) and _allowed(acl, who, "egress", "reply", k.info)
        assert _allowed(acl, who, "ingress", "declare_liveliness_subscriber", k.alive)
        assert not _allowed(acl, who, "ingress", "put", k.state)  # nobody but the server publishes state
        assert not _allowed(acl, who, "ingress", "declare_queryable", k.skill)  # nor answers skill queries
    for key in (k.skill, k.sim("reset"), k.robot_ops):
        assert _allowed(acl, "commander", "ingress", "query", key) and not _allowed(acl, "viewer", "ingress", "query", key)
    assert _allowed(acl, "commander", "ingress", "put", k.stream) and not _allowed(acl, "viewer", "ingress", "put", k.stream)
    assert _allowed(acl, "viewer", "ingress", "declare_subscriber", k.stream)  # a viewer's recorder keeps the stream
    assert not _allowed(acl, "viewer", "egress", "declare_subscriber", k.stream)  # so its publisher sends nothing
    lease = f"{k.lease}/alice-1234"
    assert _allowed(acl, "commander", "ingress", "liveliness_token", lease)
    assert not _allowed(acl, "viewer", "ingress", "liveliness_token", lease)
    assert _allowed(acl, "local", "ingress", "query", k.skill)  # the Control PC's own scripts, on loopback tcp
    local = next(s for s in acl["subjects"] if s["id"] == "local")
    assert local == {"id": "local", "interfaces": ["lo"], "link_protocols": ["tcp"]}
    ids = {r["id"] for r in acl["rules"]}
    assert all(set(p["rules"]) <= ids for p in acl["policies"])


def test_lease_keys():
    assert Keys("panda").lease == "vilc/panda/lease" and Keys("panda").lease_all == "vilc/panda/lease/**"


# --------------------------------------------------------------------------- certificates
def test_the_lab_folder_has_a_ca_a_server_and_role_certificates(lab):
    ca = x509.load_pem_x509_certificate((lab / "ca.pem").read_bytes())
    for sub, cn, person in (("server", "vilc-server", None), ("commander-alice", "vilc-commander", "alice"),
                            ("viewer-bob", "vilc-viewer", "bob")):
        folder = lab / sub
        assert stat.S_IMODE((folder / "key.pem").stat().st_mode) == 0o600
        assert (folder / "ca.pem").read_bytes() == (lab / "ca.pem").read_bytes()
        cert = x509.load_pem_x509_certificate((folder / "cert.pem").read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        uid = cert.subject.get_attributes_for_oid(NameOID.USER_ID)
        assert (uid[0].value if uid else None) == person
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
        assert session.TlsFiles.from_dir(folder).common_name() == cn
    assert stat.S_IMODE((lab / "ca-key.pem").stat().st_mode) == 0o600
    server = x509.load_pem_x509_certificate((lab / "server" / "cert.pem").read_bytes())
    san = server.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(i) for i in san.get_values_for_type(x509.IPAddress)] == ["10.0.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["controlpc.lab"]


def test_certificates_are_not_overwritten_and_bad_requests_are_refused(lab):
    with pytest.raises(certs.CertError, match="exists; pass --force"):
        certs.make_client(lab, "viewer", "bob")
    with pytest.raises(certs.CertError, match="role"):
        certs.make_client(lab, "admin", "eve")
    with pytest.raises(certs.CertError, match="name"):
        certs.make_client(lab, "viewer", "../eve")
    with pytest.raises(certs.CertError, match="host"):
        certs.make_server(lab, [])
    before = (lab / "ca.pem").read_bytes()
    certs.make_client(lab, "viewer", "carol")  # a person added later: same CA
    assert (lab / "viewer-carol" / "ca.pem").read_bytes() == before


def test_a_certificate_folder_with_a_missing_file_is_named(tmp_path, lab):
    with pytest.raises(ValueError, match="is not a folder"):
        session.TlsFiles.from_dir(tmp_path / "nowhere")
    (tmp_path / "ca.pem").write_bytes((lab / "ca.pem").read_bytes())
    with pytest.raises(ValueError, match="cert.pem is missing"):
        session.TlsFiles.from_dir(tmp_path)


def test_vilc_certs_command(tmp_path, capsys):
    from vilc.tools import cli

    assert cli.main(["certs", str(tmp_path / "lab"), "--host", "10.0.0.1", "--commander", "alice"]) == 0
    out = capsys.readouterr().out
    assert "CN=vilc-server SAN=10.0.0.1" in out and "CN=vilc-commander person=alice" in out
    assert cli.main(["certs", str(tmp_path / "lab"), "--commander", "alice"]) == 2


# --------------------------------------------------------------------------- the server's flags
def test_server_network_flags(lab):
    args = daemon.parse_args(["--router", "--tls-dir", str(lab / "server"), "--listen", "tcp/127.0.0.1:7450",
                              "--listen", "tls/10.0.0.1:7447", "--link-lease-ms", "800"])
    config = daemon.config_from_args(args)
    assert config.listen == "tcp/127.0.0.1:7450"
    assert config.network.listen == ("tls/10.0.0.1:7447",) and config.network.router is True
    assert config.network.link_lease_ms == 800
    from vilc.server.transport import server_session_config

    conf = server_session_config(Keys("panda"), config.listen, config.network)
    assert conf["mode"] == "router" and conf["listen"]["endpoints"] == ["tcp/127.0.0.1:7450", "tls/10.0.0.1:7447"]
    assert conf["transport"]["link"]["tx"]["lease"] == 800 and "access_control" in conf
    assert daemon.config_from_args(daemon.parse_args([])).network.router is False


@pytest.mark.parametrize("argv, why", [
    (["--listen", "tls/10.0.0.1:7447"], "needs --router"),
    (["--router", "--listen", "tls/10.0.0.1:7447"], "needs the lab's certificates"),
    (["--router", "--listen", "tcp/10.0.0.1:7447"], "not encrypted"),
    (["--router", "--tls-dir", "/nonexistent", "--listen", "tls/10.0.0.1:7447"], "is not a folder"),
    (["--listen", "tcp/127.0.0.1:7447", "--listen", "tcp/127.0.0.1:7448"], "one loopback"),
])
def test_server_network_flags_refused(argv, why):
    with pytest.raises(ConfigError, match=why):
        daemon.config_from_args(daemon.parse_args(argv))


def test_the_insecure_opt_in_lets_a_plain_network_endpoint_through(caplog):
    with caplog.at_level(logging.WARNING, logger="vilc.session"):
        config = daemon.config_from_args(daemon.parse_args(["--insecure", "--listen", "tcp/10.0.0.1:7447"]))
    assert config.network.listen == ("tcp/10.0.0.1:7447",) and "INSECURE" in caplog.text


def test_vilc_allow_remote_is_the_servers_insecure_opt_in_too(monkeypatch):
    with pytest.raises(ConfigError, match="needs --router"):
        daemon.config_from_args(daemon.parse_args(["--listen", "tcp/10.0.0.1:7447"]))
    monkeypatch.setenv("VILC_ALLOW_REMOTE", "1")
    config = daemon.config_from_args(daemon.parse_args(["--listen", "tcp/10.0.0.1:7447"]))
    assert config.network.listen == ("tcp/10.0.0.1:7447",) and config.listen == "tcp/127.0.0.1:7447"
