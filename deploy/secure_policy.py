"""Who may do what on the bus: Zenoh access-control rules derived from the key registry.

Every entry of `common.contract.keys.KEY_TABLE` says who publishes its key and who uses it, in
words ("sim or bridge", "tracker, planner, viz"). `NAMES` turns those words into identities — one
per service, plus the roles of people and tools — and `rights()` turns the table into what each
identity may do, by verb and key::

    rights = identity_rights(Keys())
    rights["planner"]["publish"]      # {'srs/robot/r1/cmd_vel', 'srs/planner/r1/path', ...}
    acl = access_control(rights, local=["sim", "planner", ...], peers={"router-operator": ["hmi", ...]})

A verb stands for the Zenoh messages, and their direction as the router sees them, that it needs
(measured on Zenoh 1.10 by denying each in turn):

    publish K    put in, declare_subscriber out (the publisher learns who listens)
    subscribe K  declare_subscriber in, put out
    serve K      declare_queryable and reply in, query out (a latched key's publisher answers late joiners)
    query K      query in, reply and declare_queryable out (another host's router must learn the queryable)
    token K      liveliness_token in (each identity only its own `{ns}/@alive/<name>/*`)
    watch K      declare_liveliness_subscriber and liveliness_query in, liveliness_token out

Everything else is denied (``default_permission: deny``). The router of one host sees the router of
another as one more subject, with the union of the rights of the identities placed on that host: a
stolen operator laptop cannot drive the robot.
"""

from __future__ import annotations

import re
from typing import Iterable

from common.contract.keys import KEY_TABLE, Keys

# The identities that hold a certificate and a password. Services first: each is one `srs` command.
SERVICES = ("sim", "tracker", "explorer", "planner", "hmi", "participant", "bridge", "map")
ROLES = {
    "robot": "the robot's own drivers and ROS 2 nodes (rmw_zenoh): the bridge's and the map server's rights",
    "operator": "a person's tools (srs status, choosing the partner): reads everything, drives nothing",
    "observer": "srs status, srs record, dashboards: reads everything, puts nothing",
    "launcher": "srs demo, srs experiments live: resets and watches episodes through the simulator's control",
}
IDENTITIES = SERVICES + tuple(ROLES)

# The names KEY_TABLE uses, and the identities they stand for.
NAMES: dict[str, tuple[str, ...]] = {
    **{service: (service,) for service in SERVICES},
    "map serve": ("map",),
    "hmi --study": ("hmi",),
    "any operator": ("operator",),
    "launcher": ("launcher",),
    "experiments": ("launcher",),
    "srs status": ("operator", "observer"),
    "srs record": ("observer",),
    "viz": (),  # the Rerun logging inside each service: no bus identity of its own
    "every service": IDENTITIES,
    "every srs service": SERVICES,  # what a service's loop publishes itself (its heartbeat)
    "all": IDENTITIES,
    "all (sim time)": IDENTITIES,
}

# A role has the rights of the identities it includes, besides its own.
INCLUDES = {"robot": ("bridge", "map"), "operator": ("observer",)}

# The liveliness names (`Bus(config, service=...)`) each identity declares its token under.
TOKENS = {
    **{service: (service,) for service in SERVICES},
    "robot": ("bridge", "map", "replay"),
    "operator": ("status",),
    "observer": ("status", "record"),
    "launcher": ("demo", "experiment", "status"),
}

VERBS = ("publish", "subscribe", "serve", "query", "token", "watch")
# verb -> [(messages, flow)] the router must allow for it.
MESSAGES = {
    "publish": [(("put",), "ingress"), (("declare_subscriber",), "egress")],
    "subscribe": [(("declare_subscriber",), "ingress"), (("put",), "egress")],
    "serve": [(("declare_queryable", "reply"), "ingress"), (("query",), "egress")],
    "query": [(("query",), "ingress"), (("reply", "declare_queryable"), "egress")],
    "token": [(("liveliness_token",), "ingress")],
    "watch": [(("declare_liveliness_subscriber", "liveliness_query"), "ingress"), (("liveliness_token",), "egress")],
}

Rights = dict[str, dict[str, set[str]]]  # identity -> verb -> key expressions


class PolicyError(ValueError):
    """The key registry names someone the policy does not know (add them to NAMES)."""


def holders(words: str, column: str, key: str) -> set[str]:
    """The identities a KEY_TABLE publisher/subscriber text stands for ("sim or bridge" -> {sim, bridge})."""
    out: set[str] = set()
    for name in (n.strip() for n in re.split(r",|\bor\b", words)):
        if name not in NAMES:
            raise PolicyError(f"KEY_TABLE {key}: {column} {name!r} is not a known identity; known: {', '.join(sorted(NAMES))}")
        out.update(NAMES[name])
    return out


def ros_keys(domain_id: int) -> list[str]:
    """The bridge's side of the robot: every rmw_zenoh key of the ROS domain (topics, their advanced
    publishers' caches, liveliness), which only the bridge and the robot's own nodes touch."""
    return [f"{domain_id}/**", f"{domain_id}/**/@adv/**", f"@ros2_lv/{domain_id}/**"]


def identity_rights(keys: Keys, ros_domain: int = 0) -> Rights:
    """Every identity's rights, from KEY_TABLE (plus the ROS domain for the bridge and the robot)."""
    rights: Rights = {i: {v: set() for v in VERBS} for i in IDENTITIES}
    latched = [getattr(keys, info.attr) for info in KEY_TABLE if info.latched]
    for info in KEY_TABLE:
        key = getattr(keys, info.attr)
        writers = holders(info.publisher, "published by", key)
        readers = holders(info.subscribers, "used by", key)
        if info.kind == "pub":
            for who in writers:
                rights[who]["publish"].add(key)
                if info.latched:
                    rights[who]["serve"].add(key)
            for who in readers:
                rights[who]["subscribe"].add(key)
                if info.latched:
                    rights[who]["query"].add(key)
        elif info.kind == "query":
            for who in writers:
                rights[who]["serve"].add(key)
            for who in readers:
                rights[who]["query"].add(key)
        elif info.kind == "liveliness":
            for who in writers:
                rights[who]["token"].update(f"{key[:-2]}{name}/*" for name in TOKENS[who])  # {ns}/@alive/<name>/*
            for who in readers:
                rights[who]["watch"].add(key)
        elif info.kind == "wildcard":  # "every key of the namespace": its readers read everything, latest values too
            for who in readers:
                rights[who]["subscribe"].add(key)
                rights[who]["query"].update(latched)
        else:
            raise PolicyError(f"KEY_TABLE {key}: kind {info.kind!r} has no rule")
    for who in ("bridge", "robot"):
        for verb in VERBS:
            rights[who][verb].update(ros_keys(ros_domain))
    for role, included in INCLUDES.items():
        for other in included:
            for verb in VERBS:
                rights[role][verb] |= rights[other][verb]
    return rights


def union(rights: Rights, identities: Iterable[str]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {v: set() for v in VERBS}
    for who in identities:
        for verb in VERBS:
            out[verb] |= rights[who][verb]
    return out


def _rules_for(subject: str, verbs: dict[str, set[str]]) -> list[dict]:
    rules = []
    for verb in VERBS:
        if not verbs[verb]:
            continue
        for i, (messages, flow) in enumerate(MESSAGES[verb]):
            rules.append({"id": f"{subject} {verb} {i}", "permission": "allow", "flows": [flow],
                          "messages": list(messages), "key_exprs": sorted(verbs[verb])})
    return rules


def access_control(rights: Rights, local: Iterable[str], peers: dict[str, Iterable[str]]) -> dict:
    """A router's ``access_control`` section.

    local: the identities that may connect to this router; peers: other hosts' routers (by their
    identity name) with the identities placed on their host. A local subject is matched by its
    certificate's common name AND its user name (both are the identity's name), so a stolen key
    without the password, or the reverse, gets nothing. Another router is matched by its certificate
    alone: two routers share one session, and only the side that opened it sent a user name (the
    other side checked it against its dictionary).
    """
    subjects, rules, policies = [], [], []
    grants = [(who, rights[who], True) for who in local] + [(r, union(rights, placed), False) for r, placed in peers.items()]
    for who, verbs, with_user in grants:
        subjects.append({"id": who, "cert_common_names": [who], **({"usernames": [who]} if with_user else {})})
        own = _rules_for(who, verbs)
        rules += own
        if own:
            policies.append({"id": who, "rules": [r["id"] for r in own], "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def describe(rights: Rights) -> str:
    """The policy as text, one identity a paragraph (written beside the configs, shown by `srs secure init`)."""
    lines = []
    for who in IDENTITIES:
        lines.append(f"{who}:" + (f"  ({ROLES[who]})" if who in ROLES else ""))
        for verb in VERBS:
            if rights[who][verb]:
                lines.append(f"  {verb:9s} {', '.join(sorted(rights[who][verb]))}")
    return "\n".join(lines)
