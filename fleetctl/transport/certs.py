"""A per-launch certificate authority for Zenoh's mutual TLS, made with the ``openssl`` command.

:func:`issue` creates a fresh CA (EC P-256), signs one certificate per name
with it and deletes the CA's private key: once a launch's certificates exist,
nobody can mint another one that its router would accept.  Each leaf carries
its name as the subject CN (what zenoh's ``access_control`` matches in
``cert_common_names``) and the given subjectAltName (what a client checks the
router's certificate against).  Private keys are written mode 0600.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

CURVE = "P-256"


class CertificateError(RuntimeError):
    pass


@dataclass(frozen=True)
class Leaf:
    certificate: Path
    private_key: Path


def subject_alt_name(host: str) -> str:
    """``IP:...`` for an address, ``DNS:...`` for a name (a client verifies the router's against its endpoint)."""
    try:
        return f"IP:{ipaddress.ip_address(host.strip('[]'))}"
    except ValueError:
        return f"DNS:{host}"


def issue(out_dir: Path, ca_name: str, leaves: dict[str, str], days: int) -> tuple[Path, dict[str, Leaf]]:
    """``ca.pem`` and, for each ``{cn: subjectAltName}``, ``<cn>.pem`` / ``<cn>.key`` in ``out_dir``."""
    if shutil.which("openssl") is None:
        raise CertificateError("mutual TLS needs the openssl command (or generate with tls=False)")
    ca_cert, ca_key = out_dir / "ca.pem", out_dir / "ca.key"
    try:
        _openssl("req", "-x509", *_new_key(ca_key), "-out", ca_cert, "-days", days, "-subj", f"/CN={ca_name}",
                 "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign")
        issued = {cn: _leaf(out_dir, ca_cert, ca_key, cn, san, days) for cn, san in leaves.items()}
    finally:
        ca_key.unlink(missing_ok=True)
        (out_dir / "ca.srl").unlink(missing_ok=True)
    for path in (ca_cert, *(leaf.certificate for leaf in issued.values())):
        os.chmod(path, 0o600)  # public, but the folder is a launch's secrets: one rule for all of it
    return ca_cert, issued


def _leaf(out_dir: Path, ca_cert: Path, ca_key: Path, cn: str, san: str, days: int) -> Leaf:
    leaf = Leaf(out_dir / f"{cn}.pem", out_dir / f"{cn}.key")
    csr, ext = out_dir / f"{cn}.csr", out_dir / f"{cn}.ext"
    ext.write_text("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                   f"extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName={san}\n")
    try:
        _openssl("req", *_new_key(leaf.private_key), "-out", csr, "-subj", f"/CN={cn}")
        _openssl("x509", "-req", "-in", csr, "-CA", ca_cert, "-CAkey", ca_key, "-CAcreateserial",
                 "-out", leaf.certificate, "-days", days, "-extfile", ext)
    finally:
        csr.unlink(missing_ok=True)
        ext.unlink(missing_ok=True)
    return leaf


def _new_key(path: Path) -> list:
    path.touch(mode=0o600)  # openssl writes into it: never a moment readable by others
    os.chmod(path, 0o600)
    return ["-newkey", "ec", "-pkeyopt", f"ec_paramgen_curve:{CURVE}", "-nodes", "-keyout", path]


def _openssl(*args) -> None:
    done = subprocess.run(["openssl", *map(str, args)], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise CertificateError(f"openssl {args[0]} failed: {done.stderr.strip()[-300:]}")
