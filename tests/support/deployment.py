"""A deployment's files, made the way docs/networks.md tells an operator to: certificates from
``deploy/make-certs.sh``, password dictionaries with fresh passwords, and the Zenoh configs of
routers and clients from the shipped ``deploy/*.json5`` with only what an operator edits replaced.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import uuid
from dataclasses import dataclass
from pathlib import Path

import json5

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
USERS = ("station", "site", "monitor")


@dataclass
class Deployment:
    """Certificates, password dictionary and Zenoh configs of one test deployment.

    The configs are the shipped ``deploy/`` files with only what an operator edits
    replaced: file paths, the router's address, and the passwords.
    """

    directory: Path
    router_ips: tuple[str, ...]
    passwords: dict[str, str]
    router_config: Path

    def client_config(self, user: str, endpoint: str, password: str | None = None, ca: bool = True) -> Path:
        """Client config for ``user`` connecting to ``endpoint`` (e.g. ``tls/10.1.2.1:7448``).

        Made from ``deploy/site-zenoh.json5`` for the site user, from
        ``deploy/station-zenoh.json5`` for the others; ``password`` replaces the right one;
        ``ca=False`` leaves the deployment's CA out (the client then trusts only the
        public web PKI roots).
        """
        template = DEPLOY / ("site-zenoh.json5" if user == "site" else "station-zenoh.json5")
        cfg = json5.loads(template.read_text())
        cfg["connect"]["endpoints"] = [endpoint]
        if ca:
            cfg["transport"]["link"]["tls"]["root_ca_certificate"] = str(self.directory / "certs" / "ca.pem")
        else:
            del cfg["transport"]["link"]["tls"]["root_ca_certificate"]
        cfg["transport"]["auth"]["usrpwd"] = {"user": user, "password": password or self.passwords[user]}
        path = self.directory / f"{user}-{uuid.uuid4().hex[:6]}.json5"
        path.write_text(json.dumps(cfg, indent=2))
        return path


def _make_certs(certs: Path, ips: tuple[str, ...], name: str | None = None) -> None:
    named = ["-n", name] if name else []
    made = subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), "-o", str(certs), *named, *ips],
                          capture_output=True, text=True, timeout=60)
    if made.returncode != 0:
        raise RuntimeError(f"make-certs.sh failed: {made.stderr}")


def _users_file(path: Path, users: tuple[str, ...]) -> dict[str, str]:
    """A password dictionary with a fresh password for each of ``users``; the passwords."""
    passwords = {user: secrets.token_urlsafe(12) for user in users}
    path.write_text("".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    return passwords


def _router_config(template: str, certs: Path, cert: str, users_file: Path) -> dict:
    """The shipped router config ``template`` with this deployment's certificate and users."""
    cfg = json5.loads((DEPLOY / template).read_text())
    cfg["transport"]["link"]["tls"].update(listen_certificate=str(certs / f"{cert}.pem"),
                                           listen_private_key=str(certs / f"{cert}.key"))
    cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(users_file)
    return cfg


def make_deployment(directory: Path, router_ips: tuple[str, ...]) -> Deployment:
    """Run ``deploy/make-certs.sh`` for ``router_ips``, write a dictionary with fresh
    passwords and the router config from ``deploy/router-secure.json5``."""
    certs = directory / "certs"
    _make_certs(certs, router_ips)
    users_file = directory / "users.txt"
    passwords = _users_file(users_file, USERS)
    router_config = directory / "router.json5"
    router_config.write_text(json.dumps(_router_config("router-secure.json5", certs, "router", users_file), indent=2))
    return Deployment(directory, router_ips, passwords, router_config)


@dataclass
class LinkedDeployment(Deployment):
    """Two linked routers' files: ``router_config`` is the station-side router's
    (``deploy/router-station-side.json5``), ``site_router_config`` the site-side router's
    (``deploy/router-site-side.json5``), linking to the station-side one."""

    site_router_config: Path | None = None


def make_linked_deployment(directory: Path, station_router_ips: tuple[str, ...],
                           site_router_ips: tuple[str, ...], link_endpoint: str) -> LinkedDeployment:
    """Certificates of both routers under one CA (``make-certs.sh -n station-router`` and
    ``-n site-router``), a dictionary per router with fresh passwords, and their configs; the
    site-side router connects to ``link_endpoint`` as ``site-router``."""
    certs = directory / "certs"
    _make_certs(certs, station_router_ips, "station-router")
    _make_certs(certs, site_router_ips, "site-router")
    station_users, site_users = directory / "users-station-side.txt", directory / "users-site-side.txt"
    passwords = _users_file(station_users, ("station", "monitor", "site-router"))
    passwords |= _users_file(site_users, ("site", "estop"))
    station_side = _router_config("router-station-side.json5", certs, "station-router", station_users)
    site_side = _router_config("router-site-side.json5", certs, "site-router", site_users)
    site_side["connect"]["endpoints"] = [link_endpoint]
    site_side["transport"]["link"]["tls"]["root_ca_certificate"] = str(certs / "ca.pem")
    site_side["transport"]["auth"]["usrpwd"].update(user="site-router", password=passwords["site-router"])
    configs = directory / "router-station-side.json5", directory / "router-site-side.json5"
    for path, cfg in zip(configs, (station_side, site_side)):
        path.write_text(json.dumps(cfg, indent=2))
    return LinkedDeployment(directory, station_router_ips + site_router_ips, passwords, configs[0],
                            site_router_config=configs[1])
