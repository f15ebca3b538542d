"""Settings of every quill process: defaults < config file (`QUILL_CONFIG`) < `QUILL_*` env.

`load_settings()` returns a validated `Settings`. The config file is YAML or JSON with the same
field names as `Settings` (nested `recorder:` section, optional raw `zenoh:` overrides given as
`{"path/in/zenoh/config": value}`). `ENV_VARS` lists every environment variable quill reads;
code outside this module reads one only through `env_value` (or the `Settings` built here).
"""

from __future__ import annotations

import fnmatch
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from quill.errors import QuillError

__all__ = [
    "ENV_VARS",
    "SECRET_PATTERNS",
    "REDACTED",
    "ConfigError",
    "RecorderSettings",
    "Settings",
    "is_secret_name",
    "redact",
    "env_value",
    "load_settings",
]

ENV_VARS: dict[str, str] = {
    "QUILL_CONFIG": "path of a YAML/JSON config file (same field names as Settings)",
    "QUILL_MODE": "zenoh mode: peer (embedded, default) | client | router",
    "QUILL_CONNECT": "comma-separated zenoh endpoints to connect to, e.g. tcp/router:7447",
    "QUILL_LISTEN": "comma-separated zenoh endpoints to listen on (disables embedded slots)",
    "QUILL_CONNECT_TIMEOUT": "client mode: seconds to keep retrying the router (default 30)",
    "QUILL_PORT_BASE": "first loopback port of the embedded peer slots (default 7470)",
    "QUILL_PEER_SLOTS": "number of embedded peer slots, i.e. ports PORT_BASE.. (default 16)",
    "QUILL_TLS_ROOT_CA": "PEM file of the CA that signs the zenoh TLS certificates",
    "QUILL_TLS_CERT": "PEM certificate of this process (listen side; also connect side if mTLS)",
    "QUILL_TLS_KEY": "PEM private key matching QUILL_TLS_CERT",
    "QUILL_TLS_MTLS": "true to require client certificates (mutual TLS)",
    "QUILL_USER": "zenoh user name (user/password authentication)",
    "QUILL_PASSWORD": "zenoh password for QUILL_USER",
    "QUILL_AUTH_DICTIONARY": "router side: file of user:password lines it accepts",
    "QUILL_ACL": "router side: true to enforce the role access control of quill.access",
    "QUILL_ACL_ROLES": "router side: YAML file of role -> usernames / cert_common_names",
    "QUILL_ALLOW_INSECURE": "true to listen on a non-loopback endpoint without TLS and auth",
    "QUILL_TIMESTAMPING": "true (default) to stamp every publication with the zenoh HLC time",
    "QUILL_LOG": "zenoh log level when RUST_LOG is unset (error|warn|info|debug; default warn)",
    "QUILL_MODEL_DIR": "folder of model snapshots (default models)",
    "QUILL_RECORDINGS_DIR": "folder the recorder writes MCAP files to (default recordings)",
    "QUILL_DATA": "dataset files or folders, separated by the OS path separator (':')",
    "QUILL_RECORD_INCLUDE": "comma-separated key expressions the recorder records (quill/**)",
    "QUILL_RECORD_EXCLUDE": "comma-separated key expressions the recorder skips",
    "QUILL_RECORD_DEMOS": "recorder: summary (default: char, point counts, source; no strokes, "
    "no writer name) | full (demonstrations verbatim)",
    "QUILL_CONTROLLER_PACE": "controller: auto (default: real time while a recorder records) "
    "| realtime | fast (as fast as the simulation runs)",
    "QUILL_CACHE": "folder of the parsed-dataset cache (default ~/.cache/quill)",
    "QUILL_TRACEBACK": "set (non-empty) to print the full traceback of an unexpected CLI error",
    "QUILL_SNAPSHOT_KEY": "learner: Ed25519 private key file signing snapshots "
    "(default <model_dir>/.keys/learner.key, created on first start)",
    "QUILL_SNAPSHOT_TRUSTED_KEY": "synthesizer: the learner's public key file it trusts "
    "(default <model_dir>/.keys/learner.pub)",
    "QUILL_INSECURE_SNAPSHOTS": "true: a synthesizer with no trusted key accepts unsigned "
    "snapshots (default false: it refuses them)",
    "QUILL_ADOPT_UNSIGNED": "learner: sign unsigned snapshot files found in its model folder, "
    "e.g. from `quill train` (default true; false: skip them)",
    "QUILL_DEMO_RATE": "learner: demonstrations per second one source may send (default 2)",
    "QUILL_DEMO_BURST": "learner: demonstrations one source may send at once (default 30)",
    "QUILL_DEMO_KEY": "client: private key that signs its demonstrations "
    "(`quill keys --name SOURCE`)",
    "QUILL_DEMO_TRUSTED_KEYS": "learner: folder of SOURCE.pub keys; then only demonstrations "
    "signed by their source's key are taken",
    "QUILL_TABLET_TOKEN": "tablet gateway: the token every page and client must present "
    "(required beyond loopback)",
    "QUILL_TABLET_CERT": "tablet gateway: PEM certificate for HTTPS (required beyond loopback)",
    "QUILL_TABLET_KEY": "tablet gateway: PEM private key matching QUILL_TABLET_CERT",
}

# Settings whose name (any segment of a `zenoh:` override path too) matches one of these are
# secrets: their values never reach a log, an event or a recording (see `redact`).
SECRET_PATTERNS = ("*password*", "*passwd*", "*secret*", "*key*", "*token*", "*credential*")
REDACTED = "***"
_PRIVATE_KEY = re.compile(r"-----BEGIN [A-Z0-9 ]*PRIVATE KEY-----")

_BOOL_TRUE = {"1", "true", "yes", "on"}
_BOOL_FALSE = {"0", "false", "no", "off", ""}


class ConfigError(QuillError, ValueError):
    """The configuration file or an environment variable is invalid; says which and why."""

    code = "bad_config"


class RecorderSettings(BaseModel):
    """What the recorder subscribes to and how it chunks its MCAP files."""

    model_config = ConfigDict(extra="forbid")
    include: list[str] = Field(default_factory=lambda: ["quill/**"])
    exclude: list[str] = Field(default_factory=list)
    chunk_bytes: int = Field(default=1024 * 1024, ge=4096, le=64 * 1024 * 1024)
    flush_s: float = Field(default=0.5, gt=0.0, le=1.0)
    queue_max_msgs: int = Field(default=200_000, ge=16)
    queue_max_bytes: int = Field(default=256 * 1024 * 1024, ge=1024 * 1024)
    # quill/demo/*: children's handwriting with their names; recorded as a summary by default
    demos: Literal["summary", "full"] = "summary"


class Settings(BaseModel):
    """Everything a quill process takes from its environment; see ENV_VARS."""

    model_config = ConfigDict(extra="forbid")
    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = Field(default_factory=list)
    listen: list[str] = Field(default_factory=list)
    connect_timeout_s: float = Field(default=30.0, ge=0.0)
    port_base: int = Field(default=7470, ge=1024, le=65000)
    peer_slots: int = Field(default=16, ge=1, le=256)
    tls_root_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    tls_mtls: bool = False
    user: str | None = None
    password: str | None = None
    auth_dictionary: Path | None = None
    acl: bool = False  # router: enforce quill.access roles (zenoh access_control)
    acl_roles: Path | None = None  # router: role -> identities file (default: user = role)
    allow_insecure: bool = False  # listen beyond loopback without TLS + auth anyway
    timestamping: bool = True
    log: str = "warn"
    model_dir: Path = Path("models")
    recordings_dir: Path = Path("recordings")
    data: list[Path] = Field(default_factory=list)
    cache_dir: Path | None = None  # None: ~/.cache/quill (quill.datasets.cache)
    traceback: bool = False
    snapshot_key: Path | None = None  # None: <model_dir>/.keys/learner.key (quill.signing)
    snapshot_trusted_key: Path | None = None  # None: <model_dir>/.keys/learner.pub
    insecure_snapshots: bool = False
    adopt_unsigned: bool = True
    demo_rate_per_s: float = Field(default=2.0, gt=0.0, le=1e6)
    demo_burst: int = Field(default=30, ge=1, le=1_000_000)
    demo_key: Path | None = None  # client: signs its demonstrations (quill.signing)
    demo_trusted_keys: Path | None = None  # learner: SOURCE.pub per source; None: unsigned ok
    tablet_token: str | None = None  # tablet gateway (quill_services.tablet)
    tablet_cert: Path | None = None
    tablet_key: Path | None = None
    recorder: RecorderSettings = Field(default_factory=RecorderSettings)
    controller_pace: Literal["auto", "realtime", "fast"] = "auto"
    zenoh: dict[str, Any] = Field(default_factory=dict)

    def redacted(self) -> dict[str, Any]:
        """JSON-able dump with secrets replaced (`redact`), fit for logs and recording metadata."""
        return redact(self.model_dump(mode="json"))


def is_secret_name(name: str) -> bool:
    """True if `name` (a field, or a path like `transport/auth/usrpwd/password`) names a
    secret by SECRET_PATTERNS, whole or in any `/`- or `.`-separated segment."""
    low = str(name).lower()
    parts = [low, *re.split(r"[/.]", low)]
    return any(fnmatch.fnmatchcase(part, pat) for part in parts for pat in SECRET_PATTERNS)


def redact(value: Any) -> Any:
    """A copy of a JSON-able `value` with every secret replaced by REDACTED: values under a
    key matching SECRET_PATTERNS (at any depth, `zenoh:` override paths included) and any
    string holding a PEM private key."""
    if isinstance(value, Mapping):
        return {
            k: (REDACTED if v not in (None, "") else v) if is_secret_name(k) else redact(v)
            for k, v in value.items()
        }
    if isinstance(value, list | tuple):
        return [redact(v) for v in value]
    if isinstance(value, str) and _PRIVATE_KEY.search(value):
        return REDACTED
    return value


def _split(value: str, sep: str = ",") -> list[str]:
    return [part.strip() for part in value.split(sep) if part.strip()]


def _bool(name: str, value: str) -> bool:
    low = value.strip().lower()
    if low in _BOOL_TRUE:
        return True
    if low in _BOOL_FALSE:
        return False
    raise ConfigError(f"{name}={value!r} is not a boolean; use true or false")


def _from_env(env: Mapping[str, str]) -> dict[str, Any]:
    """Map QUILL_* variables onto Settings fields (strings; pydantic converts)."""
    scalar = {
        "QUILL_MODE": "mode",
        "QUILL_CONNECT_TIMEOUT": "connect_timeout_s",
        "QUILL_PORT_BASE": "port_base",
        "QUILL_PEER_SLOTS": "peer_slots",
        "QUILL_TLS_ROOT_CA": "tls_root_ca",
        "QUILL_TLS_CERT": "tls_cert",
        "QUILL_TLS_KEY": "tls_key",
        "QUILL_USER": "user",
        "QUILL_PASSWORD": "password",
        "QUILL_AUTH_DICTIONARY": "auth_dictionary",
        "QUILL_ACL_ROLES": "acl_roles",
        "QUILL_LOG": "log",
        "QUILL_MODEL_DIR": "model_dir",
        "QUILL_RECORDINGS_DIR": "recordings_dir",
        "QUILL_CACHE": "cache_dir",
        "QUILL_SNAPSHOT_KEY": "snapshot_key",
        "QUILL_SNAPSHOT_TRUSTED_KEY": "snapshot_trusted_key",
        "QUILL_DEMO_RATE": "demo_rate_per_s",
        "QUILL_DEMO_BURST": "demo_burst",
        "QUILL_DEMO_KEY": "demo_key",
        "QUILL_DEMO_TRUSTED_KEYS": "demo_trusted_keys",
        "QUILL_TABLET_TOKEN": "tablet_token",
        "QUILL_TABLET_CERT": "tablet_cert",
        "QUILL_TABLET_KEY": "tablet_key",
        "QUILL_CONTROLLER_PACE": "controller_pace",
    }
    out: dict[str, Any] = {field: env[name] for name, field in scalar.items() if env.get(name)}
    for name, field in (("QUILL_CONNECT", "connect"), ("QUILL_LISTEN", "listen")):
        if env.get(name):
            out[field] = _split(env[name])
    for name, field in (
        ("QUILL_TLS_MTLS", "tls_mtls"),
        ("QUILL_TIMESTAMPING", "timestamping"),
        ("QUILL_INSECURE_SNAPSHOTS", "insecure_snapshots"),
        ("QUILL_ADOPT_UNSIGNED", "adopt_unsigned"),
        ("QUILL_ACL", "acl"),
        ("QUILL_ALLOW_INSECURE", "allow_insecure"),
    ):
        if name in env:
            out[field] = _bool(name, env[name])
    if env.get("QUILL_TRACEBACK"):
        out["traceback"] = True
    if env.get("QUILL_DATA"):
        out["data"] = _split(env["QUILL_DATA"], os.pathsep)
    recorder = {}
    for name, field in (("QUILL_RECORD_INCLUDE", "include"), ("QUILL_RECORD_EXCLUDE", "exclude")):
        if name in env:
            recorder[field] = _split(env[name])
    if env.get("QUILL_RECORD_DEMOS"):
        recorder["demos"] = env["QUILL_RECORD_DEMOS"]
    if recorder:
        out["recorder"] = recorder
    return out


def _read_file(path: Path) -> dict[str, Any]:
    try:
        loaded = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"QUILL_CONFIG={path}: cannot read it ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"QUILL_CONFIG={path}: not a text file (YAML/JSON expected)") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"QUILL_CONFIG={path}: not valid YAML/JSON ({exc})") from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise ConfigError(f"QUILL_CONFIG={path}: the top level must be a mapping of settings")
    return loaded


def env_value(name: str, env: Mapping[str, str] | None = None) -> str | None:
    """The raw value of the quill variable `name` (one of ENV_VARS); None if unset or empty.

    For the few reads that need no validated `Settings` (a default path, a debugging switch);
    an undeclared name is a programming error (KeyError), so ENV_VARS stays complete.
    """
    if name not in ENV_VARS:
        raise KeyError(f"{name} is not in quill.config.ENV_VARS; declare it there first")
    return (os.environ if env is None else env).get(name) or None


def load_settings(env: Mapping[str, str] | None = None, **overrides: Any) -> Settings:
    """Build Settings from `env` (default os.environ); keyword overrides win over both."""
    env = os.environ if env is None else env
    merged: dict[str, Any] = {}
    if env.get("QUILL_CONFIG"):
        merged.update(_read_file(Path(env["QUILL_CONFIG"])))
    from_env = _from_env(env)
    if "recorder" in from_env:
        from_env["recorder"] = {**merged.get("recorder", {}), **from_env["recorder"]}
    merged.update(from_env)
    merged.update(overrides)
    try:
        return Settings.model_validate(merged)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
        )
        raise ConfigError(f"invalid quill settings: {problems}") from None
