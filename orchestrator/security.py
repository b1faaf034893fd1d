"""A run's security set-up: which endpoints are allowed, and what each session is given.

Why: secure by default. Every run authenticates every session (Zenoh's user-password
authentication; mutual TLS on ``tls/`` endpoints) and its router applies a default-deny
access-control policy (``orchestrator.acl``) over the run's own credentials
(``orchestrator.credentials``, written to ``<run folder>/credentials/``). An endpoint that
other hosts can reach must be ``tls/``; plain ``tcp/`` (or anything else) beyond loopback
is refused unless ``--insecure``, which turns all of this off and says so.

With ``--connect`` to a router the user runs, this process cannot secure that router: it
writes the configuration the router needs (``credentials/router.json5``: TLS listener,
user dictionary, access control) and says plainly that protection depends on the user
loading it.
"""

from __future__ import annotations

import base64
import ipaddress
import json
from dataclasses import dataclass, field
from pathlib import Path

from robot_agent.net import Keys
from swarm.errors import UserError

from . import acl, credentials

INSECURE_WARNING = ("swarm: warning: --insecure: no authentication, no encryption, no access "
                    "control; anyone who reaches the router can read, forge and stop this run")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


def check_endpoints(listen, connect, insecure: bool) -> None:
    """Refuse, on one line, an endpoint other hosts can reach that is not TLS."""
    if insecure:
        return
    for ep in list(listen) + list(connect):
        proto = ep.partition("/")[0]
        if proto == "tls" or is_loopback(credentials.endpoint_host(ep)):
            continue
        opt = "--listen" if ep in listen else "--connect"
        raise UserError(f"{opt} {ep}: other hosts can reach this endpoint, so it must be TLS "
                        f"(e.g. {opt} tls/{ep.partition('/')[2]}); --insecure allows it unprotected")


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


@dataclass
class RunSecurity:
    """What the router and each session of one secured run are given."""

    creds: credentials.Credentials
    policy: dict
    tls: bool
    notes: list[str] = field(default_factory=list)

    @property
    def folder(self) -> Path:
        return self.creds.folder

    def client_config(self, name: str) -> Path:
        return self.creds.path(name)

    def robot_config(self, i: int) -> Path:
        return self.creds.path(credentials.robot_name(i))

    def write_clients(self, endpoints) -> None:
        credentials.write_clients(self.creds, endpoints)

    def router_settings(self) -> dict:
        """Zenoh configuration entries (path -> value) for the run's router."""
        c = self.creds
        return {
            "access_control": self.policy,
            "transport/auth/usrpwd/dictionary_file": str(c.users_file.resolve()),
            "transport/link/tls": {
                "root_ca_certificate_base64": _b64(c.ca_pem),
                "listen_certificate_base64": _b64(c.router_cert_pem),
                "listen_private_key_base64": _b64(c.router_key_pem),
                "enable_mtls": True,
            },
        }


def prepare(keys: Keys, neighbours: list, folder: Path, *, listen, connect,
            provisioned: Path | None = None) -> RunSecurity:
    """Issue (or take from ``provisioned``) the run's credentials, write them to
    ``folder`` and build the router's policy. The client configurations follow once the
    router's endpoints are known (``RunSecurity.write_clients``); with ``connect`` they
    are those endpoints at once."""
    n = len(neighbours)
    authority, reuse = (credentials.load_provisioned(provisioned) if provisioned else (None, None))
    if reuse is not None:
        missing = [nm for nm in credentials.identity_names(n) if nm not in reuse]
        if missing:
            raise UserError(f"{provisioned}: no credentials for {', '.join(missing[:5])}"
                            f"{' ...' if len(missing) > 5 else ''} (made for fewer robots?)")
    router_eps = list(listen) or [e.replace(credentials.endpoint_host(e), "0.0.0.0", 1) for e in connect]
    creds = credentials.issue(n, keys.run, router_eps + list(connect), authority=authority, reuse=reuse)
    credentials.write(creds, folder, list(connect) or None)
    eps = list(listen) or list(connect)
    tls = bool(eps) and all(e.startswith("tls/") for e in eps)
    sec = RunSecurity(creds, acl.policy(keys, neighbours, orchestrator=bool(connect),
                                        bind_certificates=tls), tls)
    if connect:
        path = write_router_config(sec, router_eps)
        ahead = f" (or {provisioned / 'router.json5'}, made ahead with these credentials)" if provisioned else ""
        sec.notes.append(f"--connect: this run's protection depends on your router loading {path.resolve()}"
                         f"{ahead}: TLS listener, user dictionary, access control; a router without "
                         "it lets anyone who reaches it read, forge and stop the run")
    return sec


def provisioned_router_config(creds: credentials.Credentials, n_robots: int, connect) -> Path:
    """``DIR/router.json5`` for ``swarm credentials``: the router robots will connect to,
    configured before any run exists, so its policy names every run (``swarm/*/...``)
    and, the world being unknown, lets robot i receive any robot's bids (it still puts,
    declares and asks only as robot i)."""
    keys = acl.any_run()
    nbrs = [[k for k in range(n_robots) if k != i] for i in range(n_robots)]
    router_eps = [e.replace(credentials.endpoint_host(e), "0.0.0.0", 1) for e in connect]
    authority, _ = credentials.load_provisioned(creds.folder)
    rkey, rcert = authority.issue(credentials.ROUTER, server_names=credentials.server_names(
        router_eps + list(connect)))
    creds.router_key_pem, creds.router_cert_pem = rkey, rcert
    tls = all(e.startswith("tls/") for e in connect)
    sec = RunSecurity(creds, acl.policy(keys, nbrs, orchestrator=True, bind_certificates=tls), tls)
    return write_router_config(sec, router_eps)


def write_router_config(sec: RunSecurity, listen) -> Path:
    """``router.json5`` beside the credentials: a complete configuration for the user's router."""
    conf: dict = {"mode": "router", "listen": {"endpoints": list(listen)},
                  "scouting": {"multicast": {"enabled": False}}}
    for path, value in sec.router_settings().items():
        node = conf
        *head, last = path.split("/")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    path = sec.folder / "router.json5"
    credentials._write_private(path, json.dumps(conf, indent=2) + "\n")
    return path
