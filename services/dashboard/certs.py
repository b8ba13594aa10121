"""The dashboard's HTTPS certificate, signed by the deployment's CA (common/security.py
`write_tls_files`: `ca.pem`, `ca-key.pem` in the secrets directory), so a browser or client that
trusts the deployment's CA trusts the page; made with openssl like the router's."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path


def certificate_hosts(host: str) -> tuple[str, ...]:
    """The names the certificate is valid for: loopback names and the listen host (unless 0.0.0.0)."""
    hosts = ["localhost", "127.0.0.1"]
    if host and host not in hosts and host not in ("0.0.0.0", "::"):
        hosts.append(host)
    return tuple(hosts)


def write_dashboard_certificate(secrets_dir, host: str) -> dict[str, str]:
    """dashboard-cert.pem / dashboard-key.pem in `secrets_dir`, signed by its CA; the environment
    variables that point `proctor dashboard` at them."""
    d = Path(secrets_dir)
    if not (d / "ca.pem").exists() or not (d / "ca-key.pem").exists():
        raise FileNotFoundError(f"no deployment CA (ca.pem, ca-key.pem) in {d}: make it with TLS first")
    run = lambda *argv: subprocess.run(["openssl", *argv], check=True, capture_output=True)  # noqa: E731
    hosts = certificate_hosts(host)
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(d / "dashboard-key.pem"),
        "-out", str(d / "dashboard.csr"), "-subj", f"/CN={hosts[0]}")
    sans = ",".join(f"IP:{h}" if h.replace(".", "").isdigit() else f"DNS:{h}" for h in hosts)
    (d / "dashboard-ext.cnf").write_text(f"subjectAltName={sans}\nbasicConstraints=CA:FALSE\n"
                                         "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n")
    run("x509", "-req", "-in", str(d / "dashboard.csr"), "-CA", str(d / "ca.pem"), "-CAkey", str(d / "ca-key.pem"),
        "-CAcreateserial", "-out", str(d / "dashboard-cert.pem"), "-days", "825",
        "-extfile", str(d / "dashboard-ext.cnf"))
    os.chmod(d / "dashboard-key.pem", 0o600)
    return {"PROCTOR_DASHBOARD_TLS_CERT": str(d / "dashboard-cert.pem"),
            "PROCTOR_DASHBOARD_TLS_KEY": str(d / "dashboard-key.pem")}
