"""Ed25519 keys of the learner: generate, save and load PEM files, sign and verify bytes.

Only the learner holds the private key; it signs every model snapshot it saves or publishes
(quill.snapshot.sign). Every synthesizer holds the matching public key and refuses a snapshot
that this key did not sign (quill.snapshot.verify), so no other peer can replace a model.

Where the keys are (quill.config.Settings):

- `snapshot_key` (`QUILL_SNAPSHOT_KEY`): the learner's private key file. Unset: the learner
  uses `<model_dir>/.keys/learner.key` and creates the pair there on first start (this is how
  `quill up`, `quill demo` and the tests get keys on loopback without any setup).
- `snapshot_trusted_key` (`QUILL_SNAPSHOT_TRUSTED_KEY`): the public key a synthesizer trusts.
  Unset: `<model_dir>/.keys/learner.pub` (the file the learner writes on a shared disk). In
  a deployment on several hosts, copy the learner's `.pub` file and configure this path.
- `insecure_snapshots` (`QUILL_INSECURE_SNAPSHOTS=1`): a synthesizer with no trusted key then
  accepts unsigned snapshots (it still refuses a signed one it cannot verify). Without it, a
  synthesizer with no trusted key refuses every snapshot and says why in its events.

Private key files are written with mode 0600; key values never go into settings dumps, logs
or recordings (only paths, and those are redacted by quill.config.redact as `*key*` names).

Demonstration sources (a tablet, a dialogue manager) have key pairs of their own, made the
same way under their source name (`quill keys --name tablet` writes `tablet.key` and
`tablet.pub`): the client signs its demonstrations with `demo_key` (`QUILL_DEMO_KEY`), and a
learner given `demo_trusted_keys` (`QUILL_DEMO_TRUSTED_KEYS`, a folder of `SOURCE.pub` files)
takes only demonstrations signed by the key of the source they name.
"""

from __future__ import annotations

import base64
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from quill.errors import QuillError

ALGORITHM = "ed25519"
KEY_DIR = ".keys"
PRIVATE_NAME = "learner.key"
PUBLIC_NAME = "learner.pub"

__all__ = [
    "ALGORITHM",
    "SigningKeyError",
    "Signer",
    "Verifier",
    "default_key_dir",
    "generate",
    "key_id",
    "keygen",
    "source_key_path",
    "learner_key_path",
    "trusted_key_path",
    "load_private_key",
    "load_public_key",
    "save_private_key",
    "save_public_key",
]


class SigningKeyError(QuillError, ValueError):
    """A key file is missing, unreadable or not an Ed25519 PEM key; says which and why."""

    code = "bad_key"


def generate() -> Ed25519PrivateKey:
    """A new random Ed25519 private key."""
    return Ed25519PrivateKey.generate()


def key_id(public: Ed25519PublicKey) -> str:
    """Short fingerprint of a public key: the first 16 hex digits of sha256 of its raw bytes."""
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def _write(path: Path, data: bytes, mode: int) -> None:
    """Create `path` with `mode` from the start (no window where a private key is readable)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)  # the umask may have narrowed it; never widened
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_private_key(path: Path, key: Ed25519PrivateKey) -> None:
    """Write `key` as an unencrypted PKCS#8 PEM file readable by its owner only (0600)."""
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    _write(Path(path), pem, 0o600)


def save_public_key(path: Path, public: Ed25519PublicKey) -> None:
    """Write `public` as a SubjectPublicKeyInfo PEM file (0644)."""
    pem = public.public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    _write(Path(path), pem, 0o644)


def _read(path: Path, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(
            f"{what} {path} does not exist; create one with `quill keys`"
        ) from None
    except OSError as exc:
        raise SigningKeyError(f"{what} {path}: cannot read it ({exc.strerror})") from None


def load_private_key(path: Path) -> Ed25519PrivateKey:
    """The Ed25519 private key in the PEM file `path` (SigningKeyError naming the file if not)."""
    try:
        key = serialization.load_pem_private_key(_read(path, "private key"), password=None)
    except (ValueError, TypeError) as exc:
        raise SigningKeyError(f"private key {path}: not an unencrypted PEM key ({exc})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise SigningKeyError(f"private key {path}: not an Ed25519 key")
    return key


def load_public_key(path: Path) -> Ed25519PublicKey:
    """The Ed25519 public key in the PEM file `path` (SigningKeyError naming the file if not)."""
    try:
        key = serialization.load_pem_public_key(_read(path, "public key"))
    except (ValueError, TypeError) as exc:
        raise SigningKeyError(f"public key {path}: not a PEM public key ({exc})") from None
    if not isinstance(key, Ed25519PublicKey):
        raise SigningKeyError(f"public key {path}: not an Ed25519 key")
    return key


@dataclass(frozen=True)
class Signer:
    """The learner's private key: `sign(data)` gives a base64 Ed25519 signature."""

    private: Ed25519PrivateKey

    @property
    def key_id(self) -> str:
        return key_id(self.private.public_key())

    def verifier(self) -> Verifier:
        return Verifier(self.private.public_key())

    def sign(self, data: bytes) -> str:
        return base64.b64encode(self.private.sign(data)).decode()

    @classmethod
    def load(cls, path: Path) -> Signer:
        return cls(load_private_key(path))

    @classmethod
    def load_or_create(cls, path: Path) -> Signer:
        """The key in `path`; if the file does not exist, a new pair saved as `path` and
        `path` with suffix `.pub` (OSError if the folder cannot be written)."""
        path = Path(path)
        if path.exists():
            return cls.load(path)
        key = generate()
        save_public_key(path.with_suffix(".pub"), key.public_key())
        save_private_key(path, key)
        return cls(key)


@dataclass(frozen=True)
class Verifier:
    """A trusted public key: `verify(data, signature)` is True only for its own signatures."""

    public: Ed25519PublicKey

    @property
    def key_id(self) -> str:
        return key_id(self.public)

    def verify(self, data: bytes, signature: str) -> bool:
        try:
            raw = base64.b64decode(signature, validate=True)
        except (ValueError, TypeError):
            return False
        try:
            self.public.verify(raw, data)
        except InvalidSignature:
            return False
        return True

    @classmethod
    def load(cls, path: Path) -> Verifier:
        return cls(load_public_key(path))


def default_key_dir(model_dir: Path) -> Path:
    """Where the learner keeps its key pair when none is configured: `<model_dir>/.keys`."""
    return Path(model_dir) / KEY_DIR


def learner_key_path(snapshot_key: Path | None, model_dir: Path) -> Path:
    """The learner's private key file: the configured one, else the default under the folder."""
    return Path(snapshot_key) if snapshot_key else default_key_dir(model_dir) / PRIVATE_NAME


def trusted_key_path(trusted_key: Path | None, model_dir: Path) -> Path:
    """The public key a synthesizer trusts: the configured one, else the default one."""
    return Path(trusted_key) if trusted_key else default_key_dir(model_dir) / PUBLIC_NAME


def source_key_path(trusted_dir: Path, source: str) -> Path:
    """The public key of demonstration source `source` in a learner's trusted-keys folder."""
    return Path(trusted_dir) / f"{source}.pub"


def keygen(out: Path, *, name: str = "learner", force: bool = False) -> tuple[Path, Path]:
    """Write a new pair `out/<name>.key` (0600) and `out/<name>.pub` (the learner's by
    default); refuses to overwrite an existing private key unless `force` (SigningKeyError)."""
    out = Path(out)
    private, public = out / f"{name}.key", out / f"{name}.pub"
    if private.exists() and not force:
        raise SigningKeyError(f"{private} exists; keep it, or pass --force to replace it")
    key = generate()
    save_public_key(public, key.public_key())
    save_private_key(private, key)
    return private, public
