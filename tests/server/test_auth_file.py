"""Users, roles and the auth file (server.service.auth), in process: fast enough for every mutant of the auth
path (docs/testing.md). The same file through ``glider user`` and a running service: test_roles_helm.py."""
from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from pathlib import Path

import pytest

from server.service.auth import (
    ROLES,
    SHORTCUT_USER,
    AuthFileError,
    User,
    Users,
    add_user,
    list_users,
    remove_user,
    token_digest,
)

DIGEST = "0" * 64


def test_each_role_includes_the_ones_before_it_and_no_more() -> None:
    assert ROLES == ("observer", "operator", "admin")
    allowed = {r: [q for q in ROLES if User("u", r).may(q)] for r in ROLES}
    assert allowed == {"observer": ["observer"], "operator": ["observer", "operator"], "admin": list(ROLES)}


def test_the_digest_is_sha256_of_the_utf8_token() -> None:
    assert token_digest("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    assert token_digest("é") == hashlib.sha256(b"\xc3\xa9").hexdigest()


def test_the_single_token_shortcut_is_one_admin_named_operator() -> None:
    users = Users.single("t" * 20)
    assert len(users) == 1
    assert users.authenticate("t" * 20) == User(SHORTCUT_USER, "admin") and SHORTCUT_USER == "operator"
    assert users.authenticate("t" * 19) is None and users.authenticate("") is None


def test_every_user_is_found_by_their_own_token_only(tmp_path: Path) -> None:
    auth = tmp_path / "users.json"
    tokens = {name: add_user(auth, name, role) for name, role in
              (("olga", "observer"), ("alice", "operator"), ("ada", "admin"))}
    users = Users.from_file(auth)
    assert len(users) == 3
    assert {n: users.authenticate(t) for n, t in tokens.items()} == {
        "olga": User("olga", "observer"), "alice": User("alice", "operator"), "ada": User("ada", "admin")}
    assert users.authenticate("x" * 32) is None
    assert all(len(t) == 32 and re.fullmatch(r"[A-Za-z0-9_-]+", t) for t in tokens.values())  # 24 random bytes
    assert len(set(tokens.values())) == 3


def test_the_file_keeps_digests_only_mode_600_and_lists_in_order(tmp_path: Path) -> None:
    auth = tmp_path / "users.json"
    t1 = add_user(auth, "alice", "operator")
    t2 = add_user(auth, "bob", "observer")
    text = auth.read_text(encoding="utf-8")
    assert t1 not in text and t2 not in text and token_digest(t1) in text and text.endswith("}\n")
    doc = {"users": [{"name": "alice", "role": "operator", "token_sha256": token_digest(t1)},
                     {"name": "bob", "role": "observer", "token_sha256": token_digest(t2)}]}
    assert text == json.dumps(doc, indent=2) + "\n"          # one field a line: an admin reads and diffs it
    assert stat.S_IMODE(os.stat(auth).st_mode) == 0o600
    assert not auth.with_name("users.json.tmp").exists()       # written atomically, nothing left behind
    assert list_users(auth) == [User("alice", "operator"), User("bob", "observer")]


def test_adding_a_user_again_replaces_them_with_a_new_token(tmp_path: Path) -> None:
    auth = tmp_path / "users.json"
    old = add_user(auth, "alice", "operator")
    add_user(auth, "bob", "operator")
    new = add_user(auth, "alice", "admin")
    users = Users.from_file(auth)
    assert users.authenticate(old) is None and users.authenticate(new) == User("alice", "admin")
    assert list_users(auth) == [User("bob", "operator"), User("alice", "admin")]


def test_removing_a_user_says_whether_there_was_one(tmp_path: Path) -> None:
    auth = tmp_path / "users.json"
    assert list_users(auth) == [] and remove_user(auth, "nobody") is False and not auth.exists()
    gone = add_user(auth, "eve", "operator")
    kept = add_user(auth, "kim", "admin")
    before = auth.stat().st_mtime_ns
    assert remove_user(auth, "zed") is False and auth.stat().st_mtime_ns == before  # not rewritten
    assert remove_user(auth, "eve") is True
    assert list_users(auth) == [User("kim", "admin")]
    users = Users.from_file(auth)
    assert users.authenticate(gone) is None and users.authenticate(kept) is not None
    assert remove_user(auth, "kim") is True and list_users(auth) == []   # an empty file may be kept ...
    with pytest.raises(AuthFileError, match=f"^the auth file {re.escape(str(auth))} has no user: nobody could"):
        Users.from_file(auth)                                             # ... but a service refuses it


@pytest.mark.parametrize(("name", "role", "message"), [
    ("a b", "operator", "the name must match ^[A-Za-z0-9_.-]{1,32}$"),
    ("", "operator", "the name must match"),
    ("x" * 33, "operator", "the name must match"),
    ("alice", "pilot", "role must be one of observer, operator, admin"),
])
def test_a_bad_user_is_not_added(tmp_path: Path, name: str, role: str, message: str) -> None:
    auth = tmp_path / "users.json"
    with pytest.raises(AuthFileError, match="^" + re.escape(message)):
        add_user(auth, name, role)  # type: ignore[arg-type]
    assert not auth.exists()
    add_user(auth, "x" * 32, "admin")                    # the longest name, and the other characters, are fine
    add_user(auth, "a.b_c-9", "observer")
    assert [u.name for u in list_users(auth)] == ["x" * 32, "a.b_c-9"]


def _row(**fields: object) -> dict[str, object]:
    return {"name": "a", "role": "admin", "token_sha256": DIGEST, **fields}


@pytest.mark.parametrize(("doc", "message"), [
    ("not json", "the auth file {p} is not JSON: "),
    ("[]", 'the auth file {p} must be {{"users": [...]}}'),
    ('{"people": []}', 'the auth file {p} must be {{"users": [...]}}'),
    ('{"users": {}}', 'the auth file {p} must be {{"users": [...]}}'),
    ('{"users": []}', "the auth file {p} has no user: nobody could write"),
    (json.dumps({"users": ["a"]}), "{p}: user 0 must have exactly name, role and token_sha256"),
    (json.dumps({"users": [_row(), {"name": "b", "role": "admin"}]}),
     "{p}: user 1 must have exactly name, role and token_sha256"),
    (json.dumps({"users": [_row(extra=1)]}), "{p}: user 0 must have exactly name, role and token_sha256"),
    (json.dumps({"users": [_row(name=7)]}),
     "{p}: user 0: the name must be unique and match ^[A-Za-z0-9_.-]{{1,32}}$"),
    (json.dumps({"users": [_row(name="a b")]}), "{p}: user 0: the name must be unique"),
    (json.dumps({"users": [_row(), _row()]}), "{p}: user 1: the name must be unique"),
    (json.dumps({"users": [_row(role="pilot")]}), "{p}: user a: role must be one of observer, operator, admin"),
    (json.dumps({"users": [_row(token_sha256="A" * 64)]}), "{p}: user a: token_sha256 must be 64 lowercase hex"),
    (json.dumps({"users": [_row(token_sha256="0" * 63)]}), "{p}: user a: token_sha256 must be 64"),
    (json.dumps({"users": [_row(token_sha256="0" * 64 + "\n")]}), "{p}: user a: token_sha256 must be 64"),
    (json.dumps({"users": [_row(token_sha256=None)]}), "{p}: user a: token_sha256 must be 64"),
])
def test_a_bad_auth_file_is_refused_with_its_reason(tmp_path: Path, doc: str, message: str) -> None:
    path = tmp_path / "users.json"
    path.write_text(doc, encoding="utf-8")
    with pytest.raises(AuthFileError, match="^" + re.escape(message.format(p=path))):
        Users.from_file(path)
    if "has no user" in message:
        return                                           # an empty file is one ``glider user add`` may fill
    with pytest.raises(AuthFileError):                   # and nothing is added to a file that cannot be read
        add_user(path, "new", "admin")
    assert path.read_text(encoding="utf-8") == doc


def test_an_unreadable_auth_file_is_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "none.json"
    with pytest.raises(AuthFileError, match=f"^cannot read the auth file {re.escape(str(missing))}: No such file"):
        Users.from_file(missing)
    with pytest.raises(AuthFileError, match=r"^cannot read the auth file .*: Is a directory"):
        Users.from_file(tmp_path)
