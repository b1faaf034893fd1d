"""The router's access-control policy for one run: least privilege, default deny.

Why: the router is where every message between two processes passes, so it is where an
identity's rights are enforced (Zenoh's ``access_control``; subjects are the user names
of user-password authentication, and on TLS-only routers also the certificate's common
name, both at once). Zenoh filters each message twice on its way through the router:
``ingress`` (what a session may send in) and ``egress`` (what it may be sent), so each
identity gets both halves:

robot i
    in:  put ``robot/i/bids``, ``robot/i/state``; its token ``alive/i``; subscribe to its
         neighbours' bids and ``ctl/**``; liveliness subscriber (and query) on ``alive/*``;
         the query ``ctl/view/i``
    out: puts on its neighbours' bids and ``ctl/**``; tokens ``alive/*``; the reply to
         ``ctl/view/i``; the subscriptions to its own keys (else its publishers, seeing
         no subscriber, send nothing)
orchestrator (only when it is a client of a router the user runs)
    in:  put ``ctl/**``; the queryable and replies on ``ctl/view/*``; its token;
         subscribe to ``robot/*/state``, liveliness of ``alive/*``
    out: states, tokens, the queries ``ctl/view/*``, subscriptions to ``ctl/**``
observer
    in:  subscribe to anything of the run, liveliness subscriber and query
    out: every put and token of the run; it never puts, declares or answers anything

Everything else, and anyone matching no subject, is denied. The embedded router's own
session (the orchestrator) is local to the router and not filtered.
"""

from __future__ import annotations

from robot_agent.net import Keys

from .credentials import OBSERVER, ORCHESTRATOR, robot_name


def any_run() -> Keys:
    """The keys of every run (``swarm/*/...``): for a router configured ahead of runs
    (``swarm credentials``), whose run ids are not known yet."""
    keys = Keys("any")
    keys.run, keys.prefix = "*", "swarm/*"
    return keys


def _rule(rid: str, flow: str, messages, keys) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": sorted(set(keys))}


def robot_rules(keys: Keys, i: int, neighbours, n_robots: int) -> list[dict]:
    p, r = keys.prefix, f"r{i}"
    heard = keys.bid_subscriptions(i, neighbours, n_robots)
    return [
        _rule(f"{r}-put", "ingress", ["put"], [keys.bids(i), keys.state(i)]),
        _rule(f"{r}-token", "ingress", ["liveliness_token"], [keys.alive(i)]),
        _rule(f"{r}-sub", "ingress", ["declare_subscriber"], heard + [keys.ctl("**")]),
        _rule(f"{r}-live", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [f"{p}/alive/*", keys.orchestrator_alive]),
        _rule(f"{r}-ask", "ingress", ["query"], [keys.view(i)]),
        _rule(f"{r}-recv", "egress", ["put"], heard + [keys.ctl("**")]),
        _rule(f"{r}-see", "egress", ["liveliness_token"], [f"{p}/alive/*"]),
        _rule(f"{r}-answer", "egress", ["reply"], [keys.view(i)]),
        # who listens to its keys (its neighbours, the orchestrator's robot/*/state, an
        # observer's **): without these its publishers think nobody does and send nothing
        _rule(f"{r}-heard", "egress", ["declare_subscriber"],
              [keys.bids(i), keys.state(i), f"{p}/robot/*/state", f"{p}/**"]),
    ]


def orchestrator_rules(keys: Keys) -> list[dict]:
    p, o = keys.prefix, "orch"
    return [
        _rule(f"{o}-put", "ingress", ["put"], [keys.ctl("**")]),
        _rule(f"{o}-serve", "ingress", ["declare_queryable", "reply"], [keys.view("*")]),
        _rule(f"{o}-token", "ingress", ["liveliness_token"], [keys.orchestrator_alive]),
        _rule(f"{o}-sub", "ingress", ["declare_subscriber"], [f"{p}/robot/*/state"]),
        _rule(f"{o}-live", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [f"{p}/alive/*"]),
        _rule(f"{o}-recv", "egress", ["put"], [f"{p}/robot/*/state"]),
        _rule(f"{o}-see", "egress", ["liveliness_token"], [f"{p}/alive/*"]),
        _rule(f"{o}-asked", "egress", ["query"], [keys.view("*")]),
        _rule(f"{o}-heard", "egress", ["declare_subscriber"], [keys.ctl("**")]),
    ]


def observer_rules(keys: Keys) -> list[dict]:
    p = keys.prefix
    return [
        _rule("obs-sub", "ingress", ["declare_subscriber"], [f"{p}/**"]),
        _rule("obs-live", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              [f"{p}/alive/*", f"{p}/**"]),
        _rule("obs-recv", "egress", ["put"], [f"{p}/**"]),
        _rule("obs-see", "egress", ["liveliness_token"], [f"{p}/alive/*"]),
    ]


def policy(keys: Keys, neighbours: list, *, orchestrator: bool = False,
           bind_certificates: bool = False) -> dict:
    """The ``access_control`` section for a run whose robot i has ``neighbours[i]``;
    ``orchestrator``: the orchestrator is a client (a user's router); ``bind_certificates``:
    every link is TLS, so a subject must present its own certificate as well as its password."""
    rules, subjects, policies = [], [], []

    def grant(name: str, its_rules: list[dict]) -> None:
        sid = f"as-{name}"
        subject = {"id": sid, "usernames": [name]}
        if bind_certificates:
            subject["cert_common_names"] = [name]
        subjects.append(subject)
        rules.extend(its_rules)
        policies.append({"id": f"for-{name}", "rules": [r["id"] for r in its_rules], "subjects": [sid]})

    for i, nbrs in enumerate(neighbours):
        grant(robot_name(i), robot_rules(keys, i, nbrs, len(neighbours)))
    if orchestrator:
        grant(ORCHESTRATOR, orchestrator_rules(keys))
    grant(OBSERVER, observer_rules(keys))
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
