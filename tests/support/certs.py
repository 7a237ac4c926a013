"""A throwaway certificate authority for the TLS tests, made with the ``openssl`` command line.

``make_pki(folder)`` writes a CA, a server certificate for ``127.0.0.1`` / ``localhost`` and client
certificates (common name = the client's name, as a scout's would be), all EC P-256, valid two days,
each usable for server and client authentication. Nothing is downloaded or kept beyond the folder.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

_DAYS = "2"
_CURVE = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")


@dataclass(frozen=True)
class CertPair:
    """A certificate and its private key (PEM files)."""

    cert: Path
    key: Path


@dataclass(frozen=True)
class Pki:
    """The CA certificate and the certificates it signed."""

    ca: Path
    server: CertPair
    clients: dict[str, CertPair]
    other_ca: Path
    """A second CA that signed nothing here: a client trusting it must refuse the server."""


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _ca(folder: Path, name: str) -> tuple[Path, Path]:
    cert, key = folder / f"{name}.pem", folder / f"{name}.key"
    _openssl("req", "-x509", *_CURVE, "-keyout", key.name, "-out", cert.name, "-days", _DAYS,
             "-subj", f"/CN={name}", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=folder)
    return cert, key


def _signed(folder: Path, name: str, ca: tuple[Path, Path]) -> CertPair:
    key, csr, cert, ext = (folder / f"{name}.{suffix}" for suffix in ("key", "csr", "pem", "ext"))
    _openssl("req", *_CURVE, "-keyout", key.name, "-out", csr.name, "-subj", f"/CN={name}", cwd=folder)
    ext.write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n", encoding="utf-8")
    _openssl("x509", "-req", "-in", csr.name, "-CA", ca[0].name, "-CAkey", ca[1].name, "-CAcreateserial",
             "-out", cert.name, "-days", _DAYS, "-extfile", ext.name, cwd=folder)
    return CertPair(cert, key)


def make_pki(folder: Path, clients: tuple[str, ...] = ("scout-1",)) -> Pki:
    """A CA, a server certificate and one client certificate per name, in ``folder``."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command line is needed to make test certificates")
    folder.mkdir(parents=True, exist_ok=True)
    ca = _ca(folder, "test-ca")
    other, _ = _ca(folder, "other-ca")
    return Pki(ca=ca[0], server=_signed(folder, "fusion-server", ca),
               clients={name: _signed(folder, name, ca) for name in clients}, other_ca=other)
