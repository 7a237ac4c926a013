"""The one Zenoh configuration builder, as plain JSON5 text (no zenoh import: schemas stays light).

``zenoh.Config.from_json5(zenoh_config_json(...))`` in the programs that open sessions. Multicast
scouting is off whenever endpoints are explicit: scouts and servers find each other through the
endpoints they are given, never by chance on the LAN (and multicast does not cross Docker bridges).

Security (docs/design.md "Security", docs/security.md "Zenoh"): every program shares the options of
:class:`ZenohSecurity` (``--zenoh-user``, ``--zenoh-password-file``, ``--tls-cert``, ``--tls-key``,
``--tls-ca``, ``--tls-mtls``), and :func:`security_config` turns them into Zenoh's
``transport/auth/usrpwd`` and ``transport/link/tls`` sections. A router adds its users' dictionary file
and its access-control policy (``users_file``, ``access_control``: the fusion server's
``fusion_server.zenoh_acl``). The JSON text returned holds the password in clear, as Zenoh needs it:
it goes straight into ``zenoh.Config`` and is never logged; errors name files and users, never a
secret. Passwords come from files only, never from a flag (command lines are visible to every user of
the machine through ``ps``).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator

from schemas.limits import ID_PATTERN

ZenohMode = Literal["router", "peer", "client"]


class ZenohSecurityError(ValueError):
    """A security option that cannot work (a missing or malformed password file, a lone TLS key, ...);
    the message names the option and the file, never a secret."""


class ZenohSecurity(BaseModel):
    """Authentication and TLS options of a Zenoh session, shared by the three programs' settings (their
    fields, flags, ``SCOUTMAP_*`` variables and TOML keys are these names)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    zenoh_user: str | None = Field(default=None, pattern=ID_PATTERN)
    """User name this program authenticates with on the routers it connects to (a scout's is its agent
    name, the default there)."""
    zenoh_password_file: Path | None = None
    """File holding the password of ``zenoh_user``: one line with the password, or ``user:password``
    lines (the router's dictionary format; the line of the user is used). Never the password itself on
    the command line."""
    tls_cert: Path | None = None
    """PEM certificate of this program's TLS endpoints: presented on ``tls/`` listeners, and to the
    routers it connects to under mutual TLS."""
    tls_key: Path | None = None
    """PEM private key of ``tls_cert``."""
    tls_ca: Path | None = None
    """PEM certificate of the CA that signed the peers' certificates (the routers' for a client; the
    clients' under mutual TLS)."""
    tls_mtls: bool = False
    """Mutual TLS: a listener refuses clients without a certificate signed by ``tls_ca``, a client
    presents ``tls_cert``."""

    @model_validator(mode="after")
    def _pairs(self) -> ZenohSecurity:
        """Refuse at start what Zenoh would refuse only at connect time, with a less helpful message."""
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together (a certificate needs its key)")
        if self.tls_mtls and self.tls_ca is None:
            raise ValueError("tls_mtls needs tls_ca (the CA that signed the peers' certificates)")
        return self

    @property
    def tls(self) -> TlsFiles | None:
        """The TLS files, or None when no TLS option is set."""
        if self.tls_cert is None and self.tls_ca is None:
            return None
        return TlsFiles(cert=self.tls_cert, key=self.tls_key, ca=self.tls_ca, mtls=self.tls_mtls)

    def credentials(self, default_user: str | None = None) -> Credentials | None:
        """The user and password to authenticate with, None without a password file; reads the file."""
        if self.zenoh_password_file is None:
            if self.zenoh_user is not None:
                raise ZenohSecurityError(f"zenoh_user {self.zenoh_user!r} given without zenoh_password_file")
            return None
        user = self.zenoh_user or default_user
        if user is None:
            raise ZenohSecurityError("zenoh_password_file given without zenoh_user")
        return Credentials(user, read_password(self.zenoh_password_file, user))


@dataclass(frozen=True)
class Credentials:
    """A user name and its password (hidden in reprs, so a logged object shows no secret)."""

    user: str
    password: SecretStr | str = field(repr=False)

    def secret(self) -> str:
        value = self.password
        return value.get_secret_value() if isinstance(value, SecretStr) else value


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of a TLS session (see :class:`ZenohSecurity` for each one's role)."""

    cert: Path | None = None
    key: Path | None = None
    ca: Path | None = None
    mtls: bool = False


def read_password(path: Path, user: str) -> str:
    """The password of ``user`` in ``path``: its ``user:password`` line, else the file's only line.

    Raises :class:`ZenohSecurityError` naming the file (never its content) when it is unreadable, empty,
    or holds other users' lines only.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else type(err).__name__
        raise ZenohSecurityError(f"zenoh_password_file {path}: {reason}") from None
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    prefix = f"{user}:"
    for line in lines:
        if line.startswith(prefix) and line[len(prefix):]:
            return line[len(prefix):]
    if len(lines) == 1 and not _looks_like_user_line(lines[0]):
        return lines[0]
    if not lines:
        raise ZenohSecurityError(f"zenoh_password_file {path} is empty")
    raise ZenohSecurityError(f"zenoh_password_file {path} has no password for user {user!r}")


def _looks_like_user_line(line: str) -> bool:
    """``name:rest`` with a valid user name before the colon (a bare password may contain colons, but
    one line of another user's entry must not become this user's password)."""
    name, sep, rest = line.partition(":")
    return bool(sep and rest and re.fullmatch(ID_PATTERN, name))


def dictionary_text(users: Mapping[str, str]) -> str:
    """The router's usrpwd dictionary file (``user:password`` lines); a password with a line break or a
    user with a colon cannot be written (:class:`ZenohSecurityError` names the user only)."""
    lines = []
    for user, password in sorted(users.items()):
        if ":" in user or any(c in user for c in "\r\n"):
            raise ZenohSecurityError(f"zenoh user {user!r}: a name holds no colon or line break")
        if not password or any(c in password for c in "\r\n"):
            raise ZenohSecurityError(f"zenoh user {user!r}: the password is empty or holds a line break")
        lines.append(f"{user}:{password}")
    return "\n".join(lines) + "\n"


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` readable by its owner only (created 0600, never world-readable even for
    a moment): users dictionaries, password files, router configs holding a password."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)
    return Path(path)


def tls_section(tls: TlsFiles, listening: bool, connecting: bool) -> dict[str, object]:
    """Zenoh's ``transport/link/tls``: the CA verifies the other side, the certificate is shown on
    listeners, and on connections too under mutual TLS."""
    out: dict[str, object] = {}
    if tls.ca is not None:
        out["root_ca_certificate"] = str(tls.ca)
    if tls.cert is not None and tls.key is not None:
        if listening:
            out["listen_certificate"], out["listen_private_key"] = str(tls.cert), str(tls.key)
        if connecting and tls.mtls:
            out["connect_certificate"], out["connect_private_key"] = str(tls.cert), str(tls.key)
    elif tls.mtls and connecting:
        raise ZenohSecurityError("tls_mtls on a connecting session needs tls_cert and tls_key")
    out["enable_mtls"] = bool(tls.mtls)
    return out


def zenoh_config_json(
    mode: ZenohMode,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast: bool | None = None,
    *,
    credentials: Credentials | None = None,
    tls: TlsFiles | None = None,
    users_file: Path | None = None,
    access_control: Mapping[str, object] | None = None,
) -> str:
    """JSON5 config for ``zenoh.Config.from_json5``.

    ``credentials``: the user/password this session authenticates with; ``users_file``: the dictionary
    a router checks its clients against; ``access_control``: its ACL (``fusion_server.zenoh_acl``);
    ``tls``: certificates of ``tls/`` endpoints. The text holds secrets when ``credentials`` is given:
    never log it.
    """
    cfg: dict[str, object] = {"mode": mode}
    if listen:
        cfg["listen"] = {"endpoints": list(listen)}
    if connect:
        cfg["connect"] = {"endpoints": list(connect)}
    if multicast is None:
        multicast = not (listen or connect)
    cfg["scouting"] = {"multicast": {"enabled": bool(multicast)}}
    transport: dict[str, object] = {}
    usrpwd: dict[str, str] = {}
    if credentials is not None:
        usrpwd.update(user=credentials.user, password=credentials.secret())
    if users_file is not None:
        usrpwd["dictionary_file"] = str(users_file)
    if usrpwd:
        transport["auth"] = {"usrpwd": usrpwd}
    if tls is not None:
        listening = bool(listen) and mode != "client"
        transport["link"] = {"tls": tls_section(tls, listening=listening, connecting=bool(connect))}
    if transport:
        cfg["transport"] = transport
    if access_control is not None:
        cfg["access_control"] = dict(access_control)
    return json.dumps(cfg)


def secured_config_json(
    mode: ZenohMode,
    security: ZenohSecurity,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    default_user: str | None = None,
    users_file: Path | None = None,
    access_control: Mapping[str, object] | None = None,
) -> str:
    """:func:`zenoh_config_json` with a program's security options (reads the password file)."""
    return zenoh_config_json(mode, listen, connect, credentials=security.credentials(default_user),
                             tls=security.tls, users_file=users_file, access_control=access_control)


__all__ = ["Credentials", "TlsFiles", "ZenohMode", "ZenohSecurity", "ZenohSecurityError", "dictionary_text",
           "read_password", "secured_config_json", "tls_section", "write_private",
           "zenoh_config_json"]
