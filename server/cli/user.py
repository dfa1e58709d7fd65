"""``glider user add|remove|list --auth FILE``: the operator service's users, roles and token hashes."""
from __future__ import annotations

import argparse

HELP = "manage the operator service's users and roles (the --auth file of glider serve / glider up)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=("add", "remove", "list"))
    parser.add_argument("name", nargs="?", help="the user (add, remove)")
    parser.add_argument("--role", choices=("observer", "operator", "admin"), default="operator",
                        help="observer reads; operator commands and takes the helm; admin also sets thresholds")
    parser.add_argument("--auth", required=True, metavar="FILE",
                        help="the auth file (created if missing, mode 600)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from server.service.auth import AuthFileError, add_user, list_users, remove_user

    path = Path(args.auth)
    try:
        if args.action == "list":
            for user in list_users(path):
                print(f"{user.name}\t{user.role}")
            return 0
        if not args.name:
            print(f"glider user {args.action}: give the user's name")
            return 2
        if args.action == "remove":
            if not remove_user(path, args.name):
                print(f"glider user remove: no user {args.name!r} in {path}")
                return 1
            print(f"removed {args.name} from {path}")
            return 0
        token = add_user(path, args.name, args.role)
    except AuthFileError as exc:
        print(f"glider user: {exc}")
        return 2
    # The token exists only here and in the user's hands: the file keeps its SHA-256.
    print(f"added {args.name} ({args.role}) to {path}; their token, shown this once:")
    print(token)
    return 0
