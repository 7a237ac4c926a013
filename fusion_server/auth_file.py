"""The security file of ``fusion-server --auth FILE`` (docs/design.md "Security"): who may join the
Zenoh network, and which REST tokens carry which role.

::

    [zenoh.users]            # each scout authenticates with its agent name
    scout-a = "password-a"
    fusion = "server-password"

    [rest]
    public_read = false      # reads without a token when true
    [rest.tokens]
    "token-of-the-planner" = "read"
    "token-of-the-operator" = "write"
    "token-of-the-admin" = "admin"

Secrets are held as :class:`pydantic.SecretStr`, so they print as ``**********`` in reprs, logs and
errors; :meth:`AuthFile.role_of` is the one place a presented token is compared (in constant time).
"""

from __future__ import annotations

import hmac
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError, field_validator

from fusion_server.errors import SettingsError
from schemas.keys import KeyExprError, check_id

Role = Literal["read", "write", "admin"]
ROLE_RANK: dict[Role, int] = {"read": 1, "write": 2, "admin": 3}
"""A stronger role includes every weaker one."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ZenohAuth(_Strict):
    users: dict[str, SecretStr] = Field(default_factory=dict)

    @field_validator("users")
    @classmethod
    def _names_are_ids(cls, users: dict[str, SecretStr]) -> dict[str, SecretStr]:
        for name, password in users.items():
            try:
                check_id(name, "zenoh user")
            except KeyExprError as err:
                raise ValueError(str(err)) from None
            if not password.get_secret_value():
                raise ValueError(f"zenoh user {name!r} has an empty password")
        return users


class RestAuth(_Strict):
    public_read: bool = False
    tokens: dict[SecretStr, Role] = Field(default_factory=dict)


class AuthFile(_Strict):
    zenoh: ZenohAuth = Field(default_factory=ZenohAuth)
    rest: RestAuth = Field(default_factory=RestAuth)

    def role_of(self, token: str | None) -> Role | None:
        """The role a presented bearer token carries, None for no or an unknown token."""
        if not token:
            return None
        presented = token.encode()
        found: Role | None = None
        for secret, role in self.rest.tokens.items():  # no early exit: time does not depend on the match
            if hmac.compare_digest(secret.get_secret_value().encode(), presented):
                found = role
        return found


def load_auth_file(path: Path | str) -> AuthFile:
    """Parse and check ``path``; :class:`SettingsError` names the file and the bad entry, never a secret."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise SettingsError(f"auth file {path}: {err.strerror or err}") from None
    except tomllib.TOMLDecodeError as err:
        raise SettingsError(f"auth file {path}: not TOML ({err})") from None
    try:
        return AuthFile.model_validate(data)
    except ValidationError as err:
        problems = "; ".join(f"{_where(e['loc'])}: {e['msg']}" for e in err.errors(include_input=False))
        raise SettingsError(f"auth file {path}: {problems}") from None


def _where(loc: tuple[int | str, ...]) -> str:
    """The dotted place of an error, with a token (a secret used as a key) shown as ``<token>``."""
    parts = [str(p) for p in loc]
    for i in range(1, len(parts)):
        if parts[i - 1] == "tokens" and parts[:1] == ["rest"]:
            parts[i] = "<token>"
    return ".".join(parts)
