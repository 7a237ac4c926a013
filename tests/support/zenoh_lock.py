"""Run a test open or locked: the ``--auth`` file, the scouts' password file and client configs.

``Lock.make(folder, agents, locked)`` writes (when ``locked``) an auth file with one Zenoh user per
agent plus the server's user ``fusion``, and a ``user:password`` file the scouts read; its methods give
the keyword arguments of the server's and the scouts' settings and a client session's config, so a
test parametrized over ``open`` / ``auth`` runs the same code both ways.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from schemas.zenoh_config import Credentials, TlsFiles, zenoh_config_json

SERVER_USER = "fusion"
LOCK_MODES = ("open", "auth")
"""The two ways a parametrized test runs (``@pytest.fixture(params=LOCK_MODES)``)."""


@dataclass(frozen=True)
class Lock:
    """One way of running a test's network: open (no files) or locked (``--auth``)."""

    auth_file: Path | None = None
    password_file: Path | None = None
    passwords: dict[str, str] = field(default_factory=dict, repr=False)
    rest_token: str | None = field(default=None, repr=False)
    """An admin REST token of the auth file (for the tests' HTTP reads of a locked server)."""

    @property
    def locked(self) -> bool:
        return self.auth_file is not None

    @classmethod
    def make(cls, folder: Path, agents: Sequence[str], locked: bool) -> Lock:
        if not locked:
            return cls()
        folder.mkdir(parents=True, exist_ok=True)
        passwords = {name: secrets.token_urlsafe(16) for name in (*agents, SERVER_USER)}
        users = "".join(f'"{name}" = "{pw}"\n' for name, pw in passwords.items())
        token = secrets.token_urlsafe(24)
        auth = folder / "auth.toml"
        auth.write_text(f'[zenoh.users]\n{users}\n[rest.tokens]\n"{token}" = "admin"\n', encoding="utf-8")
        lines = folder / "zenoh-passwords"
        lines.write_text("".join(f"{name}:{pw}\n" for name, pw in passwords.items()), encoding="utf-8")
        return cls(auth, lines, passwords, token)

    def server(self, *, joins_routers: bool = False) -> dict[str, Any]:
        """FusionSettings keywords: ``auth`` (and the server's own credentials when it is a client)."""
        if not self.locked:
            return {}
        extra = {"zenoh_user": SERVER_USER, "zenoh_password_file": self.password_file} if joins_routers else {}
        return {"auth": self.auth_file, **extra}

    def scout(self) -> dict[str, Any]:
        """AgentSettings keywords: the password file (the user is the agent name)."""
        return {"zenoh_password_file": self.password_file} if self.locked else {}

    def scout_flags(self) -> list[str]:
        """The same for a ``scout-agent`` command line."""
        return ["--zenoh-password-file", str(self.password_file)] if self.locked else []

    def server_flags(self, *, joins_routers: bool = False) -> list[str]:
        """The same for a ``fusion-server`` command line."""
        flags: list[str] = []
        for name, value in self.server(joins_routers=joins_routers).items():
            flags += [f"--{name.replace('_', '-')}", str(value)]
        return flags

    def http_headers(self) -> dict[str, str]:
        """The bearer header of the admin token when locked (REST reads need a token then)."""
        return {"Authorization": f"Bearer {self.rest_token}"} if self.rest_token else {}

    def credentials(self, user: str) -> Credentials | None:
        return Credentials(user, self.passwords[user]) if self.locked else None

    def client(self, endpoint: str, user: str, tls: TlsFiles | None = None) -> zenoh.Config:
        """A client session's config, authenticated as ``user`` when locked."""
        return zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint],
                                                         credentials=self.credentials(user), tls=tls))

