"""Who is asking: users, their roles, and the tokens that identify them (docs/operations.md, Roles).

Three roles, each allowing what the one before allows:

* ``observer``: reads (reads are open anyway, DESIGN.md); an observer's token identifies a read-only user, whose
  writes get 403;
* ``operator``: commands to a glider (weights, heading, controller, manual, estimator), the helm, alarm
  acknowledgements;
* ``admin``: alarm thresholds, and everything an operator may do.

Users come from an auth file (``--auth FILE``, ``GLIDER_AUTH_FILE``), JSON ``{"users": [{"name", "role",
"token_sha256"}]}``, written by ``glider user add``: it keeps the SHA-256 of each token, never the token. The
tokens are random (``secrets.token_urlsafe(24)``, 192 bits), so a plain hash is enough: no dictionary attack
applies to them, and a slow hash would only cost every request. Without an auth file, the single token of
``GLIDER_TOKEN`` / ``--token-file`` (or the generated one) is the one-operator shortcut: user ``operator`` with the
``admin`` role, as before roles existed.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

Role = Literal["observer", "operator", "admin"]
ROLES: tuple[Role, ...] = ("observer", "operator", "admin")
NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,32}$")
SHORTCUT_USER = "operator"


@dataclass(frozen=True, slots=True)
class User:
    name: str
    role: Role

    def may(self, role: Role) -> bool:
        """True if this user's role includes ``role``."""
        return ROLES.index(self.role) >= ROLES.index(role)


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class AuthFileError(ValueError):
    """An auth file that cannot be used, with the reason (never a token)."""


class Users:
    """The users the service knows, by the digest of their token."""

    def __init__(self, by_digest: dict[str, User]) -> None:
        self._by_digest = by_digest

    @classmethod
    def single(cls, token: str) -> Users:
        """The one-operator shortcut: ``token`` is user ``operator`` with the admin role."""
        return cls({token_digest(token): User(SHORTCUT_USER, "admin")})

    @classmethod
    def from_file(cls, path: Path) -> Users:
        return cls(dict(_read(path)))

    def authenticate(self, token: str) -> User | None:
        """The user of ``token``, or ``None``; compares with every digest in constant time."""
        given = token_digest(token)
        found: User | None = None
        for digest, user in self._by_digest.items():
            if hmac.compare_digest(given, digest):
                found = user
        return found

    def __len__(self) -> int:
        return len(self._by_digest)


def _read(path: Path, allow_empty: bool = False) -> list[tuple[str, User]]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise AuthFileError(f"cannot read the auth file {path}: {exc.strerror}") from None
    except ValueError as exc:
        raise AuthFileError(f"the auth file {path} is not JSON: {exc}") from None
    rows = doc.get("users") if isinstance(doc, dict) else None
    if not isinstance(rows, list):
        raise AuthFileError(f"the auth file {path} must be {{\"users\": [...]}}")
    out: list[tuple[str, User]] = []
    names: set[str] = set()
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or set(row) != {"name", "role", "token_sha256"}:
            raise AuthFileError(f"{path}: user {i} must have exactly name, role and token_sha256")
        name, role, digest = row["name"], row["role"], row["token_sha256"]
        if not (isinstance(name, str) and NAME_RE.match(name)) or name in names:
            raise AuthFileError(f"{path}: user {i}: the name must be unique and match {NAME_RE.pattern}")
        if role not in ROLES:
            raise AuthFileError(f"{path}: user {name}: role must be one of {', '.join(ROLES)}")
        if not (isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{64}", digest)):
            raise AuthFileError(f"{path}: user {name}: token_sha256 must be 64 lowercase hex digits")
        names.add(name)
        out.append((digest, User(name, role)))
    if not out and not allow_empty:
        raise AuthFileError(f"the auth file {path} has no user: nobody could write")
    return out


def add_user(path: Path, name: str, role: Role) -> str:
    """Add (or replace) ``name`` with ``role`` and a new random token in ``path``; returns the token (the only
    time it exists outside the user's hands). The file is written atomically, mode 600."""
    if not NAME_RE.match(name):
        raise AuthFileError(f"the name must match {NAME_RE.pattern}")
    if role not in ROLES:
        raise AuthFileError(f"role must be one of {', '.join(ROLES)}")
    rows = _rows(path)
    token = secrets.token_urlsafe(24)
    rows = [r for r in rows if r["name"] != name]
    rows.append({"name": name, "role": role, "token_sha256": token_digest(token)})
    _write(path, rows)
    return token


def remove_user(path: Path, name: str) -> bool:
    rows = _rows(path)
    kept = [r for r in rows if r["name"] != name]
    if len(kept) != len(rows):
        _write(path, kept)
    return len(kept) != len(rows)


def list_users(path: Path) -> list[User]:
    return [User(r["name"], r["role"]) for r in _rows(path)]


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    return [{"name": u.name, "role": u.role, "token_sha256": d} for d, u in _read(path, allow_empty=True)]


def _write(path: Path, rows: list[dict[str, str]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump({"users": rows}, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)
