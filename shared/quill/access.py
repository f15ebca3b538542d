"""Who may do what on quill's keys: roles, their grants, and the router's zenoh access control.

In a deployment every process authenticates to the router (user/password, and/or a TLS client
certificate); the router maps the identity to a *role* and its zenoh `access_control` lets each
role do only what `GRANTS` lists. Everything not granted is denied (`default_permission:
deny`); the router forwards (egress) whatever it admitted (ingress), so each message is judged
once, on the link it came in by.

| role | may, besides reading |
|---|---|
| learner | publish `quill/model/*`, `.../writer/*` (with history), answer demos and listings |
| synthesizer | answer `quill/synth`, `quill/synth/<c>`, `quill/synthesizer/models`, `quill/check` |
| controller | answer `quill/controller/{write,cancel}`; publish state, pen, ink, result, frames |
| recorder | answer `quill/recorder/control`; hold `quill/recorder/recording/<id>` (recording) |
| tablet, dialogue | send demos; ask `quill/controller/{write,cancel}`, `quill/recorder/control` |
| tablet | also: announce itself, publish its events and the study's `quill/study/response` |
| anyone else | read: subscribe to anything, query synthesis and the model listings |

Each service also announces `quill/alive/<name>` and `quill/ready/<name>[/<char>]` and
publishes `quill/events/<name>/...` for its own name only (synthesizer replicas: any name
starting with `synthesizer`); the learner also publishes its `LoadPlan` on
`quill/learner/plan` (with its history for late joiners). Writers' adapted models
(`quill/model/<c>/writer/<id>`) are models too: only the learner publishes them.

Identities: `RoleMap` (from a YAML file `role: {usernames: [...], cert_common_names: [...]}`;
by default each role's user name is the role name). `access_control(roles)` is the zenoh
config section; `router_config(settings)` the whole zenohd config (listen, TLS, users, ACL).
`quill access router-config [--out FILE]` writes it for a zenohd router (compose/);
`python -m quill.transport.router` applies the same section itself when `QUILL_ACL` is set.
`quill access pki DIR --host router` makes a CA and router certificate and
`quill access users DIR` the user table with one env file per role.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from quill import keys
from quill.config import ConfigError, Settings

__all__ = [
    "GRANTS",
    "ROLES",
    "Grant",
    "Identity",
    "Pki",
    "RoleMap",
    "access_control",
    "load_roles",
    "make_pki",
    "make_users",
    "router_config",
]

ROLES = ("learner", "synthesizer", "controller", "recorder", "tablet", "dialogue")

# zenoh's ACL message kinds (zenoh 1.x, `access_control.rules[].messages`).
PUT, DELETE, SUB, QUERY, REPLY, QUERYABLE = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
)
TOKEN, LIVELINESS_QUERY, LIVELINESS_SUB = (
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
ALL_MESSAGES = (PUT, DELETE, SUB, QUERY, REPLY, QUERYABLE, TOKEN, LIVELINESS_QUERY, LIVELINESS_SUB)

MODELS = f"{keys.ROOT}/model/*"
# zenoh-ext advanced publishers/subscribers (the models' history and miss detection) talk on
# `<key>/@adv/...`; a verbatim `@adv` chunk is matched by no wildcard, so it is named here.
MODELS_ADV = f"{MODELS}/@adv/**"
WRITER_MODELS = keys.WRITER_MODELS_ALL  # each writer's adapted models (issue 16.3)
WRITER_MODELS_ADV = f"{WRITER_MODELS}/@adv/**"
PLAN_ADV = f"{keys.LEARNER_PLAN}/@adv/**"  # the learner's LoadPlan, kept for late joiners
DEMOS = f"{keys.ROOT}/demo/*"
WRITE = keys.controller("write")
CANCEL = keys.controller("cancel")
SYNTH_CHAR = f"{keys.SYNTH}/*"


@dataclass(frozen=True)
class Grant:
    """Some zenoh message kinds allowed on some key expressions, coming in from a role."""

    messages: tuple[str, ...]
    key_exprs: tuple[str, ...]


def _service(name: str) -> tuple[Grant, ...]:
    """What every service does under its own name: liveliness and readiness tokens, events."""
    ready = f"{keys.ROOT}/ready/{name}"
    return (
        Grant((TOKEN,), (f"{keys.ROOT}/alive/{name}", ready, f"{ready}/*")),
        Grant((PUT,), (f"{keys.ROOT}/events/{name}/**",)),
    )


_SENDER = Grant((PUT, QUERY), (DEMOS, WRITE, CANCEL, keys.RECORDER_CONTROL))

# Role -> what it may send (ingress at the router). "*" is everyone, authenticated or not.
GRANTS: dict[str, tuple[Grant, ...]] = {
    "*": (
        Grant((SUB, LIVELINESS_SUB, LIVELINESS_QUERY), ("**", MODELS_ADV, WRITER_MODELS_ADV)),
        Grant((QUERY,), (keys.SYNTH, SYNTH_CHAR, keys.SYNTH_MODELS, keys.LEARNER_MODELS)),
        Grant((QUERY,), (keys.CHECK,)),
        Grant((QUERY,), (MODELS_ADV, WRITER_MODELS_ADV, PLAN_ADV)),  # late subscribers: history
    ),
    "learner": (
        Grant(
            (PUT, DELETE, QUERYABLE, REPLY, TOKEN),
            (MODELS, MODELS_ADV, WRITER_MODELS, WRITER_MODELS_ADV),
        ),
        Grant((PUT, QUERYABLE, REPLY, TOKEN), (keys.LEARNER_PLAN, PLAN_ADV)),
        Grant((QUERYABLE, REPLY), (DEMOS, keys.LEARNER_MODELS)),
        *_service("learner"),
    ),
    "synthesizer": (
        Grant((QUERYABLE, REPLY), (keys.SYNTH, SYNTH_CHAR, keys.SYNTH_MODELS, keys.CHECK)),
        *_service("synthesizer$*"),
    ),
    "controller": (
        Grant((QUERYABLE, REPLY), (WRITE, CANCEL)),
        Grant(
            (PUT,),
            tuple(keys.controller(t) for t in ("state", "pen", "ink", "result", "frames", "robot")),
        ),
        *_service("controller"),
    ),
    "recorder": (
        Grant((QUERYABLE, REPLY), (keys.RECORDER_CONTROL,)),
        Grant((TOKEN,), (keys.RECORDER_RECORDING_ALL,)),
        *_service("recorder"),
    ),
    # the gateway (quill_services.tablet), which also puts the study page's answers
    "tablet": (_SENDER, Grant((PUT,), (keys.STUDY_RESPONSE,)), *_service("tablet")),
    "dialogue": (_SENDER,),
}


class AccessError(ConfigError):
    """The role file is unreadable or names an unknown role; says which and why."""


@dataclass(frozen=True)
class Identity:
    """How the router recognises a role: any of these user names or certificate common names."""

    usernames: tuple[str, ...] = ()
    cert_common_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class RoleMap:
    """Role -> Identity. A role with no identity has no member (nobody gets its grants)."""

    identities: dict[str, Identity] = field(default_factory=dict)

    @classmethod
    def default(cls) -> RoleMap:
        """Each role's user name is the role's own name (learner, synthesizer, ...)."""
        return cls({role: Identity(usernames=(role,)) for role in ROLES})


def load_roles(path: Path | None) -> RoleMap:
    """The RoleMap of a YAML/JSON file `role: {usernames: [...], cert_common_names: [...]}`;
    `None`: `RoleMap.default()`. Roles left out of the file have no member."""
    if path is None:
        return RoleMap.default()
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise AccessError(f"QUILL_ACL_ROLES={path}: cannot read it ({exc})") from None
    if not isinstance(doc, dict):
        raise AccessError(f"QUILL_ACL_ROLES={path}: the top level must map roles to identities")
    out: dict[str, Identity] = {}
    for role, spec in doc.items():
        if role not in ROLES:
            raise AccessError(f"QUILL_ACL_ROLES={path}: unknown role {role!r}; one of {ROLES}")
        spec = spec or {}
        extra = set(spec) - {"usernames", "cert_common_names"}
        if not isinstance(spec, dict) or extra:
            raise AccessError(
                f"QUILL_ACL_ROLES={path}: role {role!r} takes usernames and cert_common_names"
            )
        out[role] = Identity(
            usernames=tuple(str(u) for u in spec.get("usernames") or ()),
            cert_common_names=tuple(str(c) for c in spec.get("cert_common_names") or ()),
        )
    return RoleMap(out)


def _subjects(role: str, identity: Identity) -> list[dict[str, Any]]:
    """One zenoh subject per kind of identity: user names OR common names (a subject with
    both lists would require both)."""
    out = []
    if identity.usernames:
        out.append({"id": f"{role}-users", "usernames": list(identity.usernames)})
    if identity.cert_common_names:
        out.append({"id": f"{role}-certs", "cert_common_names": list(identity.cert_common_names)})
    return out


def access_control(roles: RoleMap | None = None) -> dict[str, Any]:
    """The zenoh `access_control` config section enforcing GRANTS for `roles`."""
    roles = RoleMap.default() if roles is None else roles
    rules: list[dict[str, Any]] = [
        {
            "id": "forward",
            "messages": list(ALL_MESSAGES),
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": ["**", MODELS_ADV, WRITER_MODELS_ADV],
        }
    ]
    subjects: list[dict[str, Any]] = [{"id": "everyone"}]
    policies: list[dict[str, Any]] = []
    for role, grants in GRANTS.items():
        ids = [f"{role}-{i}" if role != "*" else f"everyone-{i}" for i in range(len(grants))]
        rules += [
            {
                "id": rid,
                "messages": list(g.messages),
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": list(g.key_exprs),
            }
            for rid, g in zip(ids, grants, strict=True)
        ]
        if role == "*":
            policies.append(
                {"id": "everyone", "rules": ["forward", *ids], "subjects": ["everyone"]}
            )
            continue
        role_subjects = _subjects(role, roles.identities.get(role, Identity()))
        if role_subjects:
            subjects += role_subjects
            policies.append(
                {"id": role, "rules": ids, "subjects": [s["id"] for s in role_subjects]}
            )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """`{"a/b/c": v}` -> `{"a": {"b": {"c": v}}}` (a zenohd config file is nested)."""
    out: dict[str, Any] = {}
    for path, value in flat.items():
        node = out
        *parents, leaf = path.split("/")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def router_config(settings: Settings) -> dict[str, Any]:
    """The whole config of a router for `settings` (mode, listen, TLS, users, ACL) as a
    nested dict, for `zenohd -c FILE`; the same entries `quill.transport.config` applies.
    Refuses (ConfigError) an insecure non-loopback listen, like every quill process."""
    from quill.transport.config import router_entries

    return _nest(router_entries(settings.model_copy(update={"mode": "router"})))


@dataclass(frozen=True)
class Pki:
    """A CA and the router's certificate and key (PEM files)."""

    ca: Path
    cert: Path
    key: Path


def make_pki(folder: Path, hosts: list[str], days: int = 365, clients: tuple[str, ...] = ()) -> Pki:
    """A new CA (`ca.pem`; its key is not kept) and a router certificate (`router.pem`,
    `router-key.pem`, mode 0600) valid for the names and IP addresses `hosts`; for each common
    name in `clients`, a client certificate `<cn>.pem` / `<cn>-key.pem` for mutual TLS (the
    router's ACL can name it in `cert_common_names`).

    For tests and first deployments; a site with its own CA gives its files instead.
    """
    import datetime as dt
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    if not hosts:
        raise AccessError("a router certificate needs at least one host name or IP address")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))

    def subject(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def builder(cn: str, issuer: x509.Name, key: ec.EllipticCurvePrivateKey, ca: bool):
        return (
            x509.CertificateBuilder()
            .subject_name(subject(cn))
            .issuer_name(issuer)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = builder("quill CA", subject("quill CA"), ca_key, True).sign(ca_key, hashes.SHA256())
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        builder(hosts[0], ca_cert.subject, key, False)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .sign(ca_key, hashes.SHA256())
    )

    def write(cert_path: Path, key_path: Path, cert: x509.Certificate, key: Any) -> None:
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        key_path.touch(mode=0o600)
        key_path.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )

    pki = Pki(folder / "ca.pem", folder / "router.pem", folder / "router-key.pem")
    pki.ca.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    write(pki.cert, pki.key, cert, key)
    for cn in clients:
        client_key = ec.generate_private_key(ec.SECP256R1())
        client = builder(cn, ca_cert.subject, client_key, False).sign(ca_key, hashes.SHA256())
        write(folder / f"{cn}.pem", folder / f"{cn}-key.pem", client, client_key)
    return pki


def make_users(folder: Path, users: tuple[str, ...] = ROLES) -> Path:
    """A random password per user: the router's `users.txt` (`user:password` lines) and one
    `<user>.env` file (QUILL_USER, QUILL_PASSWORD) per user, all mode 0600; users.txt's path."""
    import secrets

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    passwords = {user: secrets.token_urlsafe(18) for user in users}
    table = folder / "users.txt"
    table.touch(mode=0o600)
    table.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()), encoding="utf-8")
    for user, password in passwords.items():
        env = folder / f"{user}.env"
        env.touch(mode=0o600)
        env.write_text(f"QUILL_USER={user}\nQUILL_PASSWORD={password}\n", encoding="utf-8")
    return table
