"""Authentication and access control for a Proctor deployment's Zenoh router.

Every service connects with its own user name and password (Zenoh `usrpwd`); the router accepts only
the users in its credentials dictionary and applies an access-control list that **denies by
default**: each role may do exactly what its services do (`role_grants`, the table below; `P` is the
deployment's prefix), and nothing else, on any key.

| role       | puts                                   | subscribes to                      | other |
|------------|----------------------------------------|------------------------------------|-------|
| actor      | `P/actor/*/transitions`, `state`, `frame` | `P/actor/*/control`, `cmd`, `P/learner/weights`, `flow`, `ack` | queries weights; token `P/alive/actor/*`; liveliness subscriber `P/actor/*/watch/*`, `P/alive/learner/*` |
| learner    | `P/learner/weights`, `flow`, `stats`, `ack` | `P/actor/*/transitions`            | serves weights; token `P/alive/learner/*` |
| supervisor | `P/actor/*/control`, `cmd` (oracle), `P/supervisor/leases`, `interventions` | `P/actor/*/state`, `P/supervisor/heartbeat` | serves `takeover`, `release`; token |
| evaluator  | `P/evaluator/metrics`                  | `P/learner/weights`, `P/supervisor/leases` | queries weights; asks for `P/alive/learner/*`; token |
| watcher    | -                                      | `P/evaluator/metrics`, `P/supervisor/leases` | - |
| station    | `P/actor/*/cmd`, `P/supervisor/heartbeat`, device keys | `P/actor/*/state`, `control`, `frame`, device keys | queries `takeover`, `release`, device keys; tokens `P/alive/station/*`, `P/actor/*/watch/*`; asks for `P/alive/supervisor/*` |
| bridge     | device keys                            | -                                  | serves device keys (a bridge's cache) |
| dashboard  | `P/actor/*/cmd`, `P/supervisor/heartbeat` (its browser stations) | `P/evaluator/metrics`, `P/supervisor/leases`, `interventions`, `P/learner/stats`, `P/actor/*/state`, `control`, `frame` | queries `takeover`, `release`; tokens `P/alive/dashboard/*`, `P/alive/station/*`, `P/actor/*/watch/*`; asks for `P/alive/supervisor/*` |

Device keys (`DEVICE_KEYS`) are the dVRK MTMs' CRTK and console topics in both key layouts of
services/teleop/mtm.py (zenoh-bridge-ros2dds `[ns/]MTMR/...`, rmw_zenoh `{domain}/[ns/]MTMR/.../
{type}/{hash}`): `**/MTMR/**`, `**/MTML/**`, `**/console/**`. Only station users and the `bridge`
user (the ROS 2 bridge's login) may publish on them, so no other logged-in user can drive an actor
through an attached MTM station. Those patterns also match keys under the prefix (an actor named
`MTMR`), so there (`P/**/MTMR/**`, ...) the bridge may do nothing and a station nothing but
subscribe: actor ids `MTMR`, `MTML` and `console` are reserved (stations cannot command them). The joystick and keyboard are local devices: no Zenoh keys.

Flows: a put travels as an *ingress* put from its publisher and an *egress* put to each subscriber
(and a declared publisher sends only once the router told it, by an egress `declare_subscriber`,
that someone subscribes: the actor's frames rely on that matching status too),
a query as an ingress query to the router and an egress query to the queryable, and its replies the
other way (a querier is also told of the queryable, egress `declare_queryable`: a host router that
logs in as an actor routes the actors' queries by it); so a "subscribes" grant is ingress `declare_subscriber` + egress `put`, and so on
(`_verbs`). `write_deployment_secrets(dir)` makes fresh random passwords, one file per user (mode
0600), the router's `credentials.txt` dictionary and `router-secure.json5`; `proctor secure init`
calls it. Nothing secret is committed: tests and `proctor up` generate their own. usrpwd alone does
not encrypt; for links between hosts add TLS (`tls_*` arguments of `router_secure_config`).
"""
from __future__ import annotations

import json
import os
import secrets
import subprocess
from dataclasses import dataclass
from pathlib import Path

#: user names of the roles; stations are listed separately (any number of them)
SERVICE_USERS = ("router", "learner", "supervisor", "evaluator", "actor", "watcher", "bridge", "dashboard")
#: the dashboard's web login (services/dashboard): a user of the web page, not of the router
DASHBOARD_WEB_USER = "researcher"
DASHBOARD_WEB_PASSWORD_FILE = "dashboard-web.password"
DEFAULT_STATIONS = ("station",)
#: the MTMs' and the console's ROS 2 topics in both layouts, any namespace or domain in front
DEVICE_KEYS = ("**/MTMR/**", "**/MTML/**", "**/console/**")
#: every message kind of Zenoh's access control
MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
            "declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True)
class Grant:
    """One permission of a role: `messages` in `flow` (ingress: from the user to the router; egress:
    from the router to the user) on key expressions that include the message's key."""

    flow: str
    messages: tuple
    keys: tuple


def _verbs():
    """What each thing a service does needs from the router, as grants (see the module docstring)."""
    def grants(*pairs):
        return lambda *keys: [Grant(flow, (message,), tuple(keys)) for flow, message in pairs]

    return {
        # a declared publisher sends only while the router has told it of a matching subscriber
        "puts": grants(("ingress", "put"), ("egress", "declare_subscriber")),
        "subscribes": grants(("ingress", "declare_subscriber"), ("egress", "put")),
        # a router linked in as this user (an actor host's router) must hear of the queryable to route a query to it
        "queries": grants(("ingress", "query"), ("egress", "reply"), ("egress", "declare_queryable")),
        "serves": grants(("ingress", "declare_queryable"), ("egress", "query"), ("ingress", "reply")),
        "declares_token": grants(("ingress", "liveliness_token")),
        "watches_tokens": grants(("ingress", "declare_liveliness_subscriber"), ("egress", "liveliness_token")),
        "asks_tokens": grants(("ingress", "liveliness_query"), ("egress", "liveliness_token")),
    }


def role_grants(prefix: str = "proctor") -> dict[str, list[Grant]]:
    """role -> everything that role's services do on the router (the table of the module docstring)."""
    P, v = prefix, _verbs()
    actor = f"{P}/actor/*"
    roles = {
        "actor": [*v["puts"](f"{actor}/transitions", f"{actor}/state", f"{actor}/frame"),  # frames while matched
                  *v["subscribes"](f"{actor}/control", f"{actor}/cmd", f"{actor}/sync", f"{P}/learner/weights",
                                   f"{P}/learner/flow", f"{P}/learner/ack"),
                  *v["queries"](f"{P}/learner/weights"),
                  *v["declares_token"](f"{P}/alive/actor/*"),
                  *v["watches_tokens"](f"{actor}/watch/*", f"{P}/alive/learner/*")],
        "learner": [*v["puts"](f"{P}/learner/weights", f"{P}/learner/flow", f"{P}/learner/stats", f"{P}/learner/ack",
                               f"{actor}/sync"),
                    *v["subscribes"](f"{actor}/transitions"),
                    *v["serves"](f"{P}/learner/weights"),
                    *v["declares_token"](f"{P}/alive/learner/*")],
        "supervisor": [*v["puts"](f"{actor}/control", f"{actor}/cmd", f"{actor}/sync", f"{P}/supervisor/leases",
                                  f"{P}/supervisor/interventions"),
                       *v["subscribes"](f"{actor}/state", f"{P}/supervisor/heartbeat"),
                       *v["serves"](f"{P}/supervisor/takeover", f"{P}/supervisor/release"),
                       *v["declares_token"](f"{P}/alive/supervisor/*")],
        "evaluator": [*v["puts"](f"{P}/evaluator/metrics"),
                      *v["subscribes"](f"{P}/learner/weights", f"{P}/supervisor/leases"),
                      *v["queries"](f"{P}/learner/weights"),
                      *v["declares_token"](f"{P}/alive/evaluator/*"),
                      *v["asks_tokens"](f"{P}/alive/learner/*")],
        "watcher": [*v["subscribes"](f"{P}/evaluator/metrics", f"{P}/supervisor/leases")],
        "station": [*v["puts"](f"{actor}/cmd", f"{P}/supervisor/heartbeat", *DEVICE_KEYS),
                    *v["subscribes"](f"{actor}/state", f"{actor}/control", f"{actor}/frame", *DEVICE_KEYS),
                    *v["queries"](f"{P}/supervisor/takeover", f"{P}/supervisor/release", *DEVICE_KEYS),
                    *v["declares_token"](f"{P}/alive/station/*", f"{actor}/watch/*"),
                    *v["asks_tokens"](f"{P}/alive/supervisor/*")],
        "bridge": [*v["puts"](*DEVICE_KEYS), *v["serves"](*DEVICE_KEYS)],
        "dashboard": [*v["puts"](f"{actor}/cmd", f"{P}/supervisor/heartbeat"),
                      *v["subscribes"](f"{P}/evaluator/metrics", f"{P}/supervisor/leases", f"{P}/supervisor/interventions",
                                       f"{P}/learner/stats", f"{actor}/state", f"{actor}/control", f"{actor}/frame"),
                      *v["queries"](f"{P}/supervisor/takeover", f"{P}/supervisor/release"),
                      *v["declares_token"](f"{P}/alive/dashboard/*", f"{P}/alive/station/*", f"{actor}/watch/*"),
                      *v["asks_tokens"](f"{P}/alive/supervisor/*")],
    }
    return roles


def role_denials(prefix: str = "proctor") -> dict[str, list[Grant]]:
    """Deny rules that beat a role's grants: device-key patterns reaching into the prefix."""
    inside = tuple(f"{prefix}/{key}" for key in DEVICE_KEYS)
    beyond_station = ("put", "delete", "query", "declare_queryable", "reply", "liveliness_token")
    return {"station": [Grant("ingress", beyond_station, inside), Grant("egress", ("declare_subscriber",), inside)],
            "bridge": [Grant(flow, MESSAGES, (f"{prefix}/**",)) for flow in ("ingress", "egress")]}


def role_users(stations=DEFAULT_STATIONS) -> dict[str, list[str]]:
    """role -> the user names that have it (a station role per station user name)."""
    users = {role: [role] for role in ("actor", "learner", "supervisor", "evaluator", "watcher", "bridge", "dashboard")}
    users["station"] = list(stations)
    return users


def acl(prefix: str, stations=DEFAULT_STATIONS) -> dict:
    """The `access_control` section: deny by default, each role's grants allowed to its users.

    Zenoh decides per subject: a matching deny rule of the subject denies, else a matching allow
    rule allows, else the default (deny); a user matching no subject gets the default.
    """
    rules, subjects, policies = [], [], []
    grants, denials = role_grants(prefix), role_denials(prefix)
    for role, users in role_users(stations).items():
        if not users:
            continue
        ids = []
        for permission, items in (("allow", grants[role]), ("deny", denials.get(role, []))):
            for i, g in enumerate(items):
                ids.append(f"{role}_{permission}_{i}")
                rules.append({"id": ids[-1], "permission": permission, "flows": [g.flow],
                              "messages": list(g.messages), "key_exprs": list(g.keys)})
        subjects.append({"id": f"role_{role}", "usernames": list(users)})
        policies.append({"rules": ids, "subjects": [f"role_{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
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
    # the dashboard page's login (user DASHBOARD_WEB_USER): never a router user
    files["dashboard-web"] = str(d / DASHBOARD_WEB_PASSWORD_FILE)
    _write_private(d / DASHBOARD_WEB_PASSWORD_FILE, secrets.token_urlsafe(18) + "\n")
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
