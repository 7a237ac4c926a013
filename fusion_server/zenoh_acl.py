"""The Zenoh access-control policy of a locked ScoutMap network, generated from the ``--auth`` file.

Default deny; each scout A (a user of ``[zenoh.users]``, authenticating with its agent name) gets, with
own = ``scoutmap/*/agent/A/**``:

- ingress (what A may send): ``put``, ``reply``, ``declare_queryable``, ``liveliness_token`` on own;
  ``declare_subscriber`` on its ``proprio`` and on ``scoutmap/*/fused/**``; ``query`` on
  ``fused/tile/**``, its own ``fused/applied/A`` and ``fused/task/A``;
- egress (what the router may deliver to A): ``query`` on own (the server's state queries), ``put`` on
  its ``proprio`` (a driver publishing A's frames), ``put`` and ``reply`` on ``scoutmap/*/fused/**``
  (updates, applied lists, tiles, tasks), and the declarations A must see (``declare_subscriber``,
  ``declare_queryable``, ``declare_liveliness_subscriber`` on ``scoutmap/**``).

Zenoh matches a rule when the message's key expression is *included* in one of the rule's, so an
own-prefix rule never covers another scout's keys; with the fusion server's check that a payload's
agent is its key's agent, a scout with valid credentials cannot write, declare or answer for another.
Under default deny the egress rules are as necessary as the ingress ones: without them the server's
resync queries, ``fused/updates`` and the ``applied`` replies never reach the scout
(tests/fusion_server/test_zenoh_auth.py checks both).

The embedded router applies this to every remote session; the server's own in-process session is no
remote subject. When the server joins external routers, ``python -m fusion_server.zenoh_acl`` writes
the equivalent zenohd config: the same scout policies, the server's user (its subscriptions,
queryables and queries) and router users for router-to-router links (docs/security.md "Zenoh").
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from collections.abc import Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fusion_server.auth_file import AuthFile, load_auth_file
from fusion_server.errors import SettingsError
from fusion_server.settings import FusionSettings
from schemas import keys
from schemas.zenoh_config import TlsFiles, ZenohSecurityError, dictionary_text, tls_section, write_private

Rule = dict[str, Any]

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""Every message kind of Zenoh 1.10's access control."""

ANY = "*"
"""The mission chunk of every pattern: a policy holds for all missions."""


def _root(*chunks: str) -> str:
    return "/".join((keys.ROOT, *chunks))


def scout_key_exprs(agent: str) -> dict[str, list[str]]:
    """The key expressions of scout ``agent``'s rules, by role (built from ``schemas.keys``' layout)."""
    keys.check_id(agent, "zenoh user")
    own = [_root(ANY, "agent", agent), _root(ANY, "agent", agent, "**")]
    return {
        "own": own,
        "proprio": [_root(ANY, "agent", agent, "proprio")],
        "fused": [_root(ANY, "fused", "**")],
        "queries": [_root(ANY, "fused", "tile", "**"), _root(ANY, "fused", "applied", agent),
                    _root(ANY, "fused", "task", agent)],
        "all": [_root("**")],
    }


def _rule(rule_id: str, flow: str, messages: Sequence[str], key_exprs: Sequence[str]) -> Rule:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": list(key_exprs)}


def scout_rules(agent: str) -> list[Rule]:
    """Scout ``agent``'s allow rules (module docstring)."""
    k = scout_key_exprs(agent)
    p = f"scout-{agent}"
    return [
        _rule(f"{p}-in-own", "ingress", ("put", "reply", "declare_queryable", "liveliness_token"), k["own"]),
        _rule(f"{p}-in-subscribe", "ingress", ("declare_subscriber",), k["proprio"] + k["fused"]),
        _rule(f"{p}-in-query", "ingress", ("query",), k["queries"]),
        _rule(f"{p}-out-query", "egress", ("query",), k["own"]),
        _rule(f"{p}-out-proprio", "egress", ("put",), k["proprio"]),
        _rule(f"{p}-out-fused", "egress", ("put", "reply"), k["fused"]),
        _rule(f"{p}-out-declarations", "egress",
              ("declare_subscriber", "declare_queryable", "declare_liveliness_subscriber"), k["all"]),
    ]


def server_rules(user: str) -> list[Rule]:
    """The fusion server's allow rules when it is a client of external routers (zenohd): it subscribes to
    every scout's deltas, statuses and tokens, serves ``fused/**``, asks agents for tile states."""
    keys.check_id(user, "zenoh user")
    p = f"server-{user}"
    agents = [_root(ANY, "agent", "**")]
    fused = [_root(ANY, "fused", "**")]
    return [
        _rule(f"{p}-in-agents", "ingress", ("declare_subscriber", "declare_liveliness_subscriber",
                                            "liveliness_query", "query"), agents),
        _rule(f"{p}-in-fused", "ingress", ("put", "reply", "declare_queryable", "declare_subscriber"), fused),
        _rule(f"{p}-out-agents", "egress", ("put", "reply", "liveliness_token"), agents),
        _rule(f"{p}-out-fused", "egress", ("query",), fused),
        _rule(f"{p}-out-declarations", "egress",
              ("declare_subscriber", "declare_queryable", "declare_liveliness_subscriber", "liveliness_token"),
              [_root("**")]),
    ]


def router_rules(user: str) -> list[Rule]:
    """A peer router's link: everything of ScoutMap both ways (each router polices its own clients)."""
    keys.check_id(user, "zenoh user")
    return [{"id": f"router-{user}", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": list(ALL_MESSAGES), "key_exprs": [_root("**")]}]


ROUTER_CERTS = "router-certs"
"""Id of the subject and rule of the routers known by their TLS certificate's common name."""


@dataclass(frozen=True)
class Roles:
    """Who is who among the auth file's users: the server's and routers' users, every other a scout."""

    scouts: tuple[str, ...]
    servers: tuple[str, ...] = ()
    routers: tuple[str, ...] = ()
    router_cns: tuple[str, ...] = ()
    """Common names of the peer routers' certificates (mutual TLS between routers): the router that dials
    a link authenticates with its password, but the router it dials is known to it only by certificate,
    so a mesh under default deny needs these on both sides."""

    @classmethod
    def of(cls, users: Iterable[str], servers: Collection[str] = (), routers: Collection[str] = (),
           router_cns: Collection[str] = ()) -> Roles:
        users = sorted(users)
        missing = sorted((set(servers) | set(routers)) - set(users))
        if missing:
            raise SettingsError(f"zenoh users {missing} are not in the auth file's [zenoh.users]")
        both = sorted(set(servers) & set(routers))
        if both:
            raise SettingsError(f"zenoh users {both} cannot be both server and router")
        return cls(scouts=tuple(u for u in users if u not in servers and u not in routers),
                   servers=tuple(sorted(servers)), routers=tuple(sorted(routers)),
                   router_cns=tuple(sorted(router_cns)))


def access_control(roles: Roles) -> dict[str, Any]:
    """Zenoh's ``access_control`` section: default deny, one subject and one policy per user."""
    rules: list[Rule] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for users, make in ((roles.scouts, scout_rules), (roles.servers, server_rules), (roles.routers, router_rules)):
        for user in users:
            own = make(user)
            rules += own
            subject = f"user-{user}"
            subjects.append({"id": subject, "usernames": [user]})
            policies.append({"id": f"policy-{user}", "rules": [r["id"] for r in own], "subjects": [subject]})
    if roles.router_cns:
        rule = {**router_rules("certs")[0], "id": ROUTER_CERTS}
        rules.append(rule)
        subjects.append({"id": ROUTER_CERTS, "cert_common_names": list(roles.router_cns)})
        policies.append({"id": ROUTER_CERTS, "rules": [ROUTER_CERTS], "subjects": [ROUTER_CERTS]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def users_dictionary(auth: AuthFile) -> str:
    """The router's ``user:password`` dictionary of the auth file's ``[zenoh.users]``."""
    try:
        return dictionary_text({u: pw.get_secret_value() for u, pw in auth.zenoh.users.items()})
    except ZenohSecurityError as err:
        raise SettingsError(f"auth file: {err}") from None


@dataclass(frozen=True)
class RouterAuth:
    """What the embedded router needs: its users' dictionary file and its policy."""

    users_file: Path
    access_control: dict[str, Any]


@contextlib.contextmanager
def embedded_router_auth(auth_path: Path, server_user: str | None = None) -> Iterator[RouterAuth]:
    """The embedded router's dictionary (a private temporary file, deleted on exit: Zenoh reads it when
    the session opens) and policy, from the auth file. ``server_user`` (the server's own
    ``--zenoh-user``, if it is in the file) gets the server's rules instead of a scout's."""
    auth = load_auth_file(auth_path)
    if not auth.zenoh.users:
        raise SettingsError(f"auth file {auth_path}: [zenoh.users] is empty: no scout could join")
    servers = [server_user] if server_user is not None and server_user in auth.zenoh.users else []
    policy = access_control(Roles.of(auth.zenoh.users, servers=servers))
    with tempfile.TemporaryDirectory(prefix="scoutmap-zenoh-") as folder:
        users = write_private(Path(folder) / "users", users_dictionary(auth))
        yield RouterAuth(users, policy)


def check_zenoh_security(settings: FusionSettings) -> None:
    """Fail fast, before anything starts, on security options that cannot work: an unreadable or invalid
    auth file, an empty user list on a router, a password file without this server's user
    (:class:`SettingsError`, naming files and users, never a secret)."""
    try:
        settings.credentials()
    except ZenohSecurityError as err:
        raise SettingsError(str(err)) from None
    if settings.auth is None:
        return
    auth = load_auth_file(settings.auth)
    if settings.zenoh_mode != "client":
        if not auth.zenoh.users:
            raise SettingsError(f"auth file {settings.auth}: [zenoh.users] is empty: no scout could join")
        users_dictionary(auth)
        access_control(Roles.of(auth.zenoh.users))


def zenohd_config(auth: AuthFile, users_file: Path, *, servers: Collection[str], routers: Collection[str] = (),
                  router_cns: Collection[str] = (), listen: Sequence[str] = (), connect: Sequence[str] = (),
                  dial_as: str | None = None, tls: TlsFiles | None = None) -> dict[str, Any]:
    """A complete zenohd config (JSON) equivalent to the embedded router's, for ``--connect`` setups.

    ``dial_as``: the user (of the auth file) this router authenticates as on the routers it connects to
    (the config then holds that password: keep it private). ``tls``: its certificate, key and CA for
    ``tls/`` endpoints, mutual TLS between routers when ``tls.mtls``.
    """
    usrpwd: dict[str, str] = {"dictionary_file": str(users_file)}
    if dial_as is not None:
        if dial_as not in auth.zenoh.users:
            raise SettingsError(f"zenoh user {dial_as!r} is not in the auth file's [zenoh.users]")
        usrpwd.update(user=dial_as, password=auth.zenoh.users[dial_as].get_secret_value())
    transport: dict[str, Any] = {"auth": {"usrpwd": usrpwd}}
    if tls is not None:
        try:
            transport["link"] = {"tls": tls_section(tls, listening=bool(listen), connecting=bool(connect))}
        except ZenohSecurityError as err:
            raise SettingsError(str(err)) from None
    cfg: dict[str, Any] = {"mode": "router", "scouting": {"multicast": {"enabled": False}}, "transport": transport,
                           "access_control": access_control(Roles.of(auth.zenoh.users, servers, routers, router_cns))}
    if listen:
        cfg["listen"] = {"endpoints": list(listen)}
    if connect:
        cfg["connect"] = {"endpoints": list(connect)}
    return cfg


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fusion_server.zenoh_acl``: write a zenohd config and its users file from an auth file."""
    p = argparse.ArgumentParser(prog="python -m fusion_server.zenoh_acl", description=main.__doc__)
    p.add_argument("--auth", type=Path, required=True, help="the fusion server's --auth TOML file")
    p.add_argument("--server-user", action="append", default=[], required=True,
                   help="user of the fusion server (its --zenoh-user; repeatable)")
    p.add_argument("--router-user", action="append", default=[], help="user of a peer router (repeatable)")
    p.add_argument("--router-cn", action="append", default=[],
                   help="common name of a peer router's TLS certificate (repeatable; mutual TLS between routers)")
    p.add_argument("--dial-as", metavar="USER", help="user this router authenticates as on the routers it connects to")
    p.add_argument("--tls-cert", type=Path, help="this router's PEM certificate")
    p.add_argument("--tls-key", type=Path, help="its private key")
    p.add_argument("--tls-ca", type=Path, help="the CA of the peers' certificates")
    p.add_argument("--tls-mtls", action="store_true", help="mutual TLS (needed for --router-cn)")
    p.add_argument("--listen", action="append", default=[], help="zenohd listen endpoint (repeatable)")
    p.add_argument("--connect", action="append", default=[], help="zenohd connect endpoint (repeatable)")
    p.add_argument("--users-file", type=Path, required=True,
                   help="where to write the user:password dictionary (created 0600)")
    p.add_argument("--out", type=Path, help="config file to write (default: standard output)")
    args = p.parse_args(argv)
    try:
        auth = load_auth_file(args.auth)
        tls = None
        if args.tls_cert or args.tls_ca:
            tls = TlsFiles(cert=args.tls_cert, key=args.tls_key, ca=args.tls_ca, mtls=args.tls_mtls)
        cfg = zenohd_config(auth, args.users_file.resolve(), servers=args.server_user, routers=args.router_user,
                            router_cns=args.router_cn, listen=args.listen, connect=args.connect,
                            dial_as=args.dial_as, tls=tls)
        write_private(args.users_file, users_dictionary(auth))
    except SettingsError as err:
        print(f"zenoh_acl: {err}", file=sys.stderr)
        return 2
    text = json.dumps(cfg, indent=2) + "\n"
    if args.out is None:
        sys.stdout.write(text)
    else:  # private: with --dial-as it holds this router's password
        write_private(args.out, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
