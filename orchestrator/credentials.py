"""A run's credentials: its own certificate authority and one identity per participant.

Why: a run must only admit its own processes, and each of them as exactly one identity
(robot i, the orchestrator, an observer) that the router's access-control policy
(``orchestrator.acl``) names. Zenoh does the security (TLS, mutual TLS, user-password
authentication, ``access_control``); this module only makes the material it needs, with
``cryptography`` (ECDSA P-256 keys):

* ``ca.pem``: the authority's certificate (never its key: a per-run authority's key is
  dropped once every certificate is issued, so nobody can issue another);
* ``<name>.json5``: a complete Zenoh client configuration for identity ``<name>``
  (``robot-<i>``, ``orchestrator``, ``observer``): connect endpoint, the authority as TLS
  root, the identity's client certificate and key (inline, base64, so the one file is
  all a robot on another host needs), its user name and password; ``<name>.key.pem`` and
  ``<name>.cert.pem`` beside it hold the same key material for other tools;
* ``router.key.pem`` / ``router.cert.pem`` and ``users.txt``: the router's server
  certificate (names and addresses robots connect to) and the user-password dictionary.

Every file is written mode 0600 inside a 0700 folder. Bringing an authority
(``swarm credentials DIR``, then ``swarm run --credentials DIR``) keeps its key in DIR so
that a run can sign its router certificate, and reuses DIR's identities, so robots on
other hosts can be provisioned before the run.
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import json
import os
import secrets
import socket
from dataclasses import dataclass, field
from pathlib import Path

from swarm.errors import UserError

CA_CERT = "ca.pem"
CA_KEY = "ca.key.pem"        # only in a folder made by `swarm credentials`
USERS = "users.txt"
ROUTER = "router"
ORCHESTRATOR = "orchestrator"
OBSERVER = "observer"
VALID_DAYS = 30


def robot_name(i: int) -> str:
    return f"robot-{i}"


@dataclass
class Identity:
    """One participant: user name (= certificate common name), password, key, cert."""

    name: str
    password: str
    key_pem: bytes
    cert_pem: bytes


@dataclass
class Credentials:
    """The material of one run (``issue``/``load``) and where it was written."""

    ca_pem: bytes
    identities: dict[str, Identity] = field(default_factory=dict)
    router_key_pem: bytes = b""
    router_cert_pem: bytes = b""
    folder: Path | None = None

    def path(self, name: str) -> Path:
        return self.folder / f"{name}.json5"

    @property
    def users_file(self) -> Path:
        return self.folder / USERS

    def file(self, what: str) -> Path:
        return self.folder / what


# -- certificates --------------------------------------------------------------------

def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:      # pragma: no cover - a dependency of the package
        raise UserError("the `cryptography` package is needed for a secured run "
                        "(pip install cryptography), or use --insecure") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _key():
    _, _, _, ec, _, _ = _crypto()
    return ec.generate_private_key(ec.SECP256R1())


def _key_pem(key) -> bytes:
    _, _, ser, _, _, _ = _crypto()
    return key.private_bytes(ser.Encoding.PEM, ser.PrivateFormat.PKCS8, ser.NoEncryption())


def _cert_pem(cert) -> bytes:
    _, _, ser, _, _, _ = _crypto()
    return cert.public_bytes(ser.Encoding.PEM)


def _name(cn: str):
    x509, _, _, _, _, NameOID = _crypto()
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


class Authority:
    """A certificate authority that issues client and server certificates."""

    def __init__(self, key, cert):
        self.key, self.cert = key, cert

    @classmethod
    def new(cls, name: str) -> "Authority":
        x509, hashes, _, _, _, _ = _crypto()
        key = _key()
        now = datetime.datetime.now(datetime.timezone.utc)
        subject = _name(f"swarm CA {name}")
        cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, key_cert_sign=True, crl_sign=True,
                                             encipher_only=False, decipher_only=False), critical=True)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                .sign(key, hashes.SHA256()))
        return cls(key, cert)

    @classmethod
    def load(cls, folder: Path) -> "Authority":
        x509, _, ser, _, _, _ = _crypto()
        try:
            cert = x509.load_pem_x509_certificate((folder / CA_CERT).read_bytes())
            key = ser.load_pem_private_key((folder / CA_KEY).read_bytes(), password=None)
        except (OSError, ValueError) as exc:
            raise UserError(f"{folder}: not a credentials folder with {CA_CERT} and {CA_KEY} "
                            f"(make one with `swarm credentials {folder}`): {exc}") from None
        return cls(key, cert)

    def issue(self, cn: str, *, server_names=()) -> tuple[bytes, bytes]:
        """(key PEM, certificate PEM) for ``cn``: a client certificate, or a server one
        when ``server_names`` (host names and addresses) are given. The extended key
        usage keeps the two apart: a robot's certificate cannot serve as the router's."""
        x509, hashes, _, _, EKU, _ = _crypto()
        key = _key()
        now = datetime.datetime.now(datetime.timezone.utc)
        b = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(self.cert.subject)
             .public_key(key.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(now - datetime.timedelta(minutes=5))
             .not_valid_after(min(now + datetime.timedelta(days=VALID_DAYS), self.cert.not_valid_after_utc))
             .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
             .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                          key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, key_cert_sign=False, crl_sign=False,
                                          encipher_only=False, decipher_only=False), critical=True))
        if server_names:
            sans = []
            for n in dict.fromkeys(server_names):
                try:
                    sans.append(x509.IPAddress(ipaddress.ip_address(n)))
                except ValueError:
                    sans.append(x509.DNSName(n))
            b = (b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
                 .add_extension(x509.ExtendedKeyUsage([EKU.SERVER_AUTH]), critical=False))
        else:
            b = (b.add_extension(x509.SubjectAlternativeName([x509.DNSName(cn)]), critical=False)
                 .add_extension(x509.ExtendedKeyUsage([EKU.CLIENT_AUTH]), critical=False))
        return _key_pem(key), _cert_pem(b.sign(self.key, hashes.SHA256()))

    def identity(self, name: str) -> Identity:
        key, cert = self.issue(name)
        return Identity(name, secrets.token_urlsafe(24), key, cert)


def server_names(endpoints) -> list[str]:
    """The names and addresses a router listening on ``endpoints`` is reached by: the
    hosts named, and for a wildcard address this host's names and addresses."""
    names = ["localhost", "127.0.0.1", "::1"]
    for ep in endpoints:
        host = endpoint_host(ep)
        if host in ("0.0.0.0", "::", ""):
            hn = socket.gethostname()
            names += [hn, socket.getfqdn()]
            try:
                names += [ai[4][0] for ai in socket.getaddrinfo(hn, None)]
            except OSError:
                pass
        else:
            names.append(host)
    return list(dict.fromkeys(n.split("%")[0] for n in names if n))


def endpoint_host(ep: str) -> str:
    """The host of ``proto/host:port`` (brackets of an IPv6 address removed)."""
    addr = ep.partition("/")[2].split("#")[0]
    host = addr.rpartition(":")[0]
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


# -- client configurations ------------------------------------------------------------

def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def client_config(ident: Identity, ca_pem: bytes, connect) -> dict:
    """A complete Zenoh client configuration for ``ident`` (module doc)."""
    from robot_agent.net import session_tuning
    conf = {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {"root_ca_certificate_base64": _b64(ca_pem),
                             "connect_certificate_base64": _b64(ident.cert_pem),
                             "connect_private_key_base64": _b64(ident.key_pem),
                             "enable_mtls": True, "verify_name_on_connect": True}},
            "auth": {"usrpwd": {"user": ident.name, "password": ident.password}},
        },
    }
    for path, value in session_tuning().items():
        node = conf
        *head, last = path.split("/")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    return conf


def read_client_config(path: Path) -> Identity:
    """The identity inside a client configuration written by ``client_config``."""
    try:
        conf = json.loads(Path(path).read_text())
        tls = conf["transport"]["link"]["tls"]
        user = conf["transport"]["auth"]["usrpwd"]
        return Identity(user["user"], user["password"],
                        base64.b64decode(tls["connect_private_key_base64"]),
                        base64.b64decode(tls["connect_certificate_base64"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{path}: not a credential written by swarm: {exc}") from None


# -- files ----------------------------------------------------------------------------

def _write_private(path: Path, data: bytes | str) -> None:
    """Create ``path`` mode 0600 from the start (never readable by others, even briefly)."""
    if isinstance(data, str):
        data = data.encode()
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)


def _folder(path: Path) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    os.chmod(path, 0o700)
    return path


def write(creds: Credentials, folder: Path, connect=None, *,
          ca_key_pem: bytes | None = None) -> Credentials:
    """Write ``creds`` into ``folder`` (module doc); ``connect``: the endpoints the client
    configurations name (None: written later by ``write_clients``)."""
    folder = _folder(folder)
    creds.folder = folder
    _write_private(folder / CA_CERT, creds.ca_pem)
    if ca_key_pem is not None:
        _write_private(folder / CA_KEY, ca_key_pem)
    for name, ident in creds.identities.items():
        _write_private(folder / f"{name}.key.pem", ident.key_pem)
        _write_private(folder / f"{name}.cert.pem", ident.cert_pem)
    if creds.router_cert_pem:
        _write_private(folder / f"{ROUTER}.key.pem", creds.router_key_pem)
        _write_private(folder / f"{ROUTER}.cert.pem", creds.router_cert_pem)
    _write_private(folder / USERS, "".join(f"{i.name}:{i.password}\n" for i in creds.identities.values()))
    if connect is not None:
        write_clients(creds, connect)
    return creds


def write_clients(creds: Credentials, connect) -> None:
    """The identities' client configurations, naming ``connect`` (once the router's
    endpoints are known)."""
    for name, ident in creds.identities.items():
        _write_private(creds.folder / f"{name}.json5",
                       json.dumps(client_config(ident, creds.ca_pem, connect), indent=2) + "\n")


def identity_names(n_robots: int) -> list[str]:
    return [robot_name(i) for i in range(n_robots)] + [ORCHESTRATOR, OBSERVER]


def issue(n_robots: int, run: str, listen, *, authority: Authority | None = None,
          reuse: dict[str, Identity] | None = None) -> Credentials:
    """A new authority (or ``authority``), one identity per robot plus the orchestrator
    and the observer (those in ``reuse`` kept), and a router certificate for ``listen``."""
    from cryptography.hazmat.primitives import serialization as ser
    ca = authority or Authority.new(run)
    reuse = reuse or {}
    ids = {n: reuse.get(n) or ca.identity(n) for n in identity_names(n_robots)}
    rkey, rcert = ca.issue(ROUTER, server_names=server_names(listen))
    return Credentials(ca.cert.public_bytes(ser.Encoding.PEM), ids, rkey, rcert)


def provision(folder: Path, n_robots: int, connect) -> Credentials:
    """``swarm credentials``: an authority kept in ``folder`` (its key included) and the
    identities of ``n_robots`` robots, the orchestrator and the observer, made ahead of
    runs so that robots on other hosts can be given theirs."""
    ca = Authority.new(Path(folder).name or "swarm")
    creds = issue(n_robots, "provisioned", (), authority=ca)
    creds.router_cert_pem = creds.router_key_pem = b""     # each run signs its own
    return write(creds, folder, connect, ca_key_pem=_key_pem(ca.key))


def load_provisioned(folder: Path) -> tuple[Authority, dict[str, Identity]]:
    """The authority and identities of a folder made by ``provision``."""
    folder = Path(folder)
    ca = Authority.load(folder)
    ids = {}
    for p in sorted(folder.glob("*.json5")):
        if p.stem in (ORCHESTRATOR, OBSERVER) or p.stem.startswith("robot-"):
            ident = read_client_config(p)
            ids[ident.name] = ident
    return ca, ids
