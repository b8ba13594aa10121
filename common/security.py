"""Authentication and access control for a Proctor deployment's Zenoh router.

Every service connects with its own user name and password (Zenoh `usrpwd`); the router accepts only
the users in its credentials dictionary and applies an access-control list in which

- only station users (and the supervisor, whose safety oracle is a station) may put on
  `P/actor/*/cmd` and query `P/supervisor/takeover` / `release` or put heartbeats;
- only the supervisor may put on `P/actor/*/control` and serve the supervisor's queryables;
- only the learner may put (or serve) `P/learner/weights` and put `P/learner/flow`;
- only actors may put `P/actor/*/transitions`, `state` and `frame`;
- everything else (metrics, stats, leases, liveliness) is open to every authenticated user.

`write_deployment_secrets(dir)` makes fresh random passwords, one file per user (mode 0600), the
router's `credentials.txt` dictionary and `router-secure.json5`; `proctor secure init` calls it.
Nothing secret is committed: tests and `proctor up` generate their own. usrpwd alone does not
encrypt; for links between hosts add TLS (`tls_*` arguments of `router_secure_config`).
"""
from __future__ import annotations

import json
import os
import secrets
import subprocess
from pathlib import Path

#: user names of the roles; stations are listed separately (any number of them)
SERVICE_USERS = ("router", "learner", "supervisor", "evaluator", "actor", "watcher")
DEFAULT_STATIONS = ("station",)


def acl(prefix: str, stations=DEFAULT_STATIONS) -> dict:
    """The `access_control` section: protected keys denied to everyone, then allowed per role."""
    P = prefix
    protected = {
        "cmd": (["put", "delete"], [f"{P}/actor/*/cmd"], ["supervisor", *stations]),
        "lease": (["query", "put"], [f"{P}/supervisor/takeover", f"{P}/supervisor/release",
                                     f"{P}/supervisor/heartbeat"], ["supervisor", *stations]),
        "supervisor": (["declare_queryable", "put"], [f"{P}/actor/*/control", f"{P}/supervisor/leases",
                                                      f"{P}/supervisor/interventions"], ["supervisor"]),
        "supervisor_queryables": (["declare_queryable", "reply"], [f"{P}/supervisor/takeover", f"{P}/supervisor/release"],
                                  ["supervisor"]),
        "learner": (["put", "delete", "declare_queryable", "reply"], [f"{P}/learner/weights", f"{P}/learner/flow"],
                    ["learner"]),
        "actor": (["put", "delete"], [f"{P}/actor/*/transitions", f"{P}/actor/*/state", f"{P}/actor/*/frame"],
                  ["actor"]),
        "evaluator": (["put", "delete"], [f"{P}/evaluator/metrics"], ["evaluator"]),
    }
    # Zenoh decides per subject (a deny rule beats an allow rule of the same subject; a subject
    # with no matching rule falls back to default_permission) and allows if any subject allows. So
    # every user's subject carries the deny rule of each protected group it is not in and the
    # allow rule of each group it is in; `everyone` (any other user) is denied them all.
    rules = []
    for name, (messages, keys, _) in protected.items():
        for permission in ("deny", "allow"):
            rules.append({"id": f"{permission}_{name}", "permission": permission, "flows": ["ingress"],
                          "messages": messages, "key_exprs": keys})
    users = sorted({*SERVICE_USERS, *stations} - {"router"})
    subjects = [{"id": "everyone"}] + [{"id": f"user_{u}", "usernames": [u]} for u in users]
    policies = [{"rules": [f"deny_{name}" for name in protected], "subjects": ["everyone"]}]
    for u in users:
        policies.append({"rules": [f"{'allow' if u in allowed else 'deny'}_{name}"
                                   for name, (_, _, allowed) in protected.items()],
                         "subjects": [f"user_{u}"]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_secure_config(listen: str, credentials_file: str, router_password: str, prefix: str = "proctor",
                         stations=DEFAULT_STATIONS, tls_certificate: str | None = None,
                         tls_private_key: str | None = None) -> dict:
    """A zenohd / `proctor router --config` JSON config with usrpwd authentication and the ACL."""
    conf = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": "router", "password": router_password,
                                          "dictionary_file": credentials_file}}},
        "access_control": acl(prefix, stations),
    }
    if tls_certificate and tls_private_key:
        conf["transport"]["link"] = {"tls": {"listen_certificate": tls_certificate,
                                             "listen_private_key": tls_private_key}}
    return conf


def write_tls_files(directory, hosts=("localhost",)) -> dict:
    """A private CA (ca.pem) and a router certificate for `hosts` signed by it, with openssl.

    Clients trust ca.pem (`PROCTOR_ZENOH_TLS_CA`); the router serves router-cert.pem/router-key.pem.
    Endpoints must then name one of `hosts` (e.g. tls/localhost:7447): names are verified.
    """
    d = Path(directory)
    run = lambda *argv: subprocess.run(["openssl", *argv], check=True, capture_output=True)  # noqa: E731
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(d / "ca-key.pem"), "-out", str(d / "ca.pem"),
        "-days", "825", "-subj", "/CN=proctor-deployment-ca")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(d / "router-key.pem"), "-out", str(d / "router.csr"),
        "-subj", f"/CN={hosts[0]}")
    sans = ",".join(f"IP:{h}" if h.replace(".", "").isdigit() else f"DNS:{h}" for h in hosts)
    (d / "router-ext.cnf").write_text(f"subjectAltName={sans}\nbasicConstraints=CA:FALSE\n"
                                      "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n")
    run("x509", "-req", "-in", str(d / "router.csr"), "-CA", str(d / "ca.pem"), "-CAkey", str(d / "ca-key.pem"),
        "-CAcreateserial", "-out", str(d / "router-cert.pem"), "-days", "825", "-extfile", str(d / "router-ext.cnf"))
    for name in ("ca-key.pem", "router-key.pem"):
        os.chmod(d / name, 0o600)
    return {"ca": str(d / "ca.pem"), "certificate": str(d / "router-cert.pem"), "private_key": str(d / "router-key.pem")}


def write_deployment_secrets(directory, prefix: str = "proctor", stations=DEFAULT_STATIONS,
                             listen: str = "tcp/0.0.0.0:7447", credentials_path_in_router: str | None = None,
                             tls_hosts=None) -> dict:
    """Fresh random passwords for every user, the router dictionary and its config, in `directory`.

    Returns {user: password_file} (and "tls_ca" when `tls_hosts` is given: then the router listens
    with TLS on `listen`, which must be a tls/ endpoint naming one of the hosts).
    `credentials_path_in_router` is where the router will see credentials.txt (e.g. inside a
    container); default: the file written here.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    users = [*SERVICE_USERS, *stations]
    passwords = {u: secrets.token_urlsafe(24) for u in users}
    files = {}
    for user, password in passwords.items():
        path = d / f"{user}.password"
        _write_private(path, password + "\n")
        files[user] = str(path)
    credentials = d / "credentials.txt"
    _write_private(credentials, "".join(f"{u}:{p}\n" for u, p in passwords.items() if u != "router"))
    tls = write_tls_files(d, tuple(tls_hosts)) if tls_hosts else {}
    conf = router_secure_config(listen, credentials_path_in_router or str(credentials), passwords["router"], prefix,
                                stations, tls.get("certificate"), tls.get("private_key"))
    if tls:
        files["tls_ca"] = tls["ca"]
    _write_private(d / "router-secure.json5", json.dumps(conf, indent=2) + "\n")
    return files


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
