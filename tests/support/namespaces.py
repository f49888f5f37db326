"""Network namespaces for the across-networks tests and the linked routers.

Topology, made fresh by :func:`make_topology` and removed by :meth:`Topology.remove`::

    station ns                 router ns                       site ns
    to-router 10.N.M.2/30 ─── to-station 10.N.M.1/30
                               to-site    10.N.M.5/30 ───── to-router 10.N.M.6/30

:func:`make_linked_topology` makes four: station — router A — router B — site, in a
line, each router namespace forwarding nothing (:class:`LinkedTopology`).

Both ends of each veth pair are created inside test namespaces (never in the
host's namespace), the 10.x addresses exist only there, and the router namespace
does not forward IP packets: station and site reach each other only through the
Zenoh router process. Each namespace also has its own loopback.

Needs root and iproute2's ``ip netns``; :func:`unavailable_reason` says why not.

Also here: :func:`make_deployment` and :func:`make_linked_deployment` (certificates from
``deploy/make-certs.sh``, fresh passwords, configs from the shipped ``deploy/*.json5``), :func:`start_router` and
:func:`tool` (processes inside a namespace), :class:`JsonLines` (their output), and
the pytest fixtures ``topology``, ``deployment``, ``linked_topology`` and ``linked_deployment``
(module-scoped; the namespaces and every process started in them are removed even when a test
fails).
"""

from __future__ import annotations

import json
import os
import random
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import json5
import pytest

IP = shutil.which("ip")


def _ip(*args: str, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
    return subprocess.run([IP or "ip", *args], capture_output=True, text=True, timeout=timeout_s)


def unavailable_reason() -> str | None:
    """Why this machine cannot make network namespaces, or None if it can."""
    if os.geteuid() != 0:
        return "network-namespace tests need root (creating namespaces and veth links)"
    if IP is None:
        return "network-namespace tests need iproute2's `ip` command"
    probe = f"hmi-probe-{uuid.uuid4().hex[:8]}"
    made = _ip("netns", "add", probe)
    if made.returncode != 0:
        return f"`ip netns add` does not work here: {made.stderr.strip()}"
    try:
        entered = _ip("netns", "exec", probe, "true")
    finally:
        _ip("netns", "del", probe)
    if entered.returncode != 0:
        return f"`ip netns exec` does not work here: {entered.stderr.strip()}"
    return None


@dataclass
class Topology:
    """The three namespaces, their addresses, and the processes started in them."""

    station: str
    router: str
    site: str
    station_ip: str
    router_station_ip: str
    router_site_ip: str
    site_ip: str
    processes: list[subprocess.Popen] = field(default_factory=list)

    @property
    def namespaces(self) -> tuple[str, ...]:
        return (self.station, self.router, self.site)

    def run(self, ns: str, *cmd: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
        """Run ``cmd`` inside namespace ``ns`` to completion (output captured as text)."""
        return subprocess.run([IP, "netns", "exec", ns, *cmd], capture_output=True, text=True,
                              timeout=timeout_s)

    def popen(self, ns: str, *cmd: str, **kwargs) -> subprocess.Popen:
        """Start ``cmd`` inside ``ns``; it is ended by :meth:`stop` or :meth:`remove`.

        ``ip netns exec`` execs the command itself, so the Popen's pid is the command's.
        """
        proc = subprocess.Popen([IP, "netns", "exec", ns, *cmd], **kwargs)
        self.processes.append(proc)
        return proc

    @staticmethod
    def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> None:
        """Send ``sig`` to one process started here and wait for it (SIGKILL if it lingers)."""
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)

    def stop_all(self) -> list[str]:
        """Stop every process started here that still runs; the problems met."""
        problems = []
        for proc in self.processes:
            try:
                self.stop(proc)
            except Exception as exc:  # keep stopping the rest
                problems.append(f"pid {proc.pid}: {exc}")
        self.processes = [p for p in self.processes if p.poll() is None]
        return problems

    def read_sysctl(self, ns: str, key: str) -> str:
        """``/proc/sys/<key>`` as seen inside ``ns`` (e.g. ``net/ipv4/ip_forward``)."""
        return _check(self.run(ns, "cat", f"/proc/sys/{key}")).stdout.strip()

    def write_sysctl(self, ns: str, key: str, value: str) -> None:
        probe = f"open('/proc/sys/{key}', 'w').write({value!r})"
        _check(self.run(ns, sys.executable, "-c", probe))

    def set_station_link(self, up: bool) -> None:
        """Bring the station↔router link down or up (at its router end, like a cut cable)."""
        _check(_ip("-n", self.router, "link", "set", "to-station", "up" if up else "down"))

    def remove(self) -> list[str]:
        """End the processes started here, delete the namespaces (and so their veth links).

        Returns the problems met, so that a finaliser can report them without masking a
        test failure.
        """
        problems = self.stop_all()
        for ns in self.namespaces:
            left = _ip("netns", "pids", ns)
            for pid in left.stdout.split():
                problems.append(f"pid {pid} still in {ns}; killed")
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except ProcessLookupError:
                    pass
            deleted = _ip("netns", "del", ns)
            if deleted.returncode != 0 and ns in _ip("netns", "list").stdout.split():
                problems.append(f"cannot delete namespace {ns}: {deleted.stderr.strip()}")
        return problems


def _check(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(result.args)}: {result.stderr.strip()}")
    return result


def _make_namespaces(topo: Topology, links: list[tuple[str, str, str, str, str, str]]) -> Topology:
    """Create ``topo``'s namespaces and the veth ``links`` (ns, dev, ip, peer ns, peer dev, peer ip;
    /30 each); no router namespace forwards. On any error everything made so far is removed."""
    created = []
    try:
        for ns in topo.namespaces:
            _check(_ip("netns", "add", ns))
            created.append(ns)
            _check(_ip("-n", ns, "link", "set", "lo", "up"))
        for ns, dev, addr, peer_ns, peer_dev, peer_addr in links:
            _check(_ip("-n", ns, "link", "add", dev, "type", "veth", "peer", "name", peer_dev, "netns", peer_ns))
            for where, name, ip in ((ns, dev, addr), (peer_ns, peer_dev, peer_addr)):
                _check(_ip("-n", where, "addr", "add", f"{ip}/30", "dev", name))
                _check(_ip("-n", where, "link", "set", name, "up"))
        for ns in topo.namespaces[1:-1]:
            topo.write_sysctl(ns, "net/ipv4/ip_forward", "0")
    except BaseException:
        for ns in created:
            _ip("netns", "del", ns)
        raise
    return topo


def _random_net() -> str:
    """The first three octets of a random 10.N.M.0/28."""
    return f"10.{random.randint(1, 254)}.{random.randrange(0, 256, 16)}"


def make_topology() -> Topology:
    """Create the station, router and site namespaces and their two links.

    Names carry a random suffix (several runs may share the machine); addresses are
    two /30 subnets of a random 10.N.M.0/28.
    """
    suffix = uuid.uuid4().hex[:8]
    net = _random_net()
    topo = Topology(
        station=f"hmi-station-{suffix}",
        router=f"hmi-router-{suffix}",
        site=f"hmi-site-{suffix}",
        station_ip=f"{net}.2",
        router_station_ip=f"{net}.1",
        router_site_ip=f"{net}.5",
        site_ip=f"{net}.6",
    )
    return _make_namespaces(topo, [
        (topo.router, "to-station", topo.router_station_ip, topo.station, "to-router", topo.station_ip),
        (topo.router, "to-site", topo.router_site_ip, topo.site, "to-router", topo.site_ip),
    ])


@dataclass
class LinkedTopology(Topology):
    """Station — router A (station side) — router B (site side) — site, in four namespaces.

    ``router`` is router A; ``router_station_ip`` is A's address towards the station and
    ``router_site_ip`` B's towards the site (as in :class:`Topology`, so the same client
    endpoints work); ``router_a_link_ip`` / ``router_b_link_ip`` are the two ends of the
    routers' link, which :meth:`set_router_link` cuts at router A's end.
    """

    router_b: str = ""
    router_a_link_ip: str = ""
    router_b_link_ip: str = ""

    @property
    def namespaces(self) -> tuple[str, ...]:
        return (self.station, self.router, self.router_b, self.site)

    def set_router_link(self, up: bool) -> None:
        """Bring the link between the two routers down or up (a cut wide-area link)."""
        _check(_ip("-n", self.router, "link", "set", "to-b", "up" if up else "down"))


def make_linked_topology(prefix: str) -> LinkedTopology:
    """The four namespaces of :class:`LinkedTopology`, named ``<prefix><role>-<random>``."""
    suffix = uuid.uuid4().hex[:6]
    net = _random_net()
    topo = LinkedTopology(
        station=f"{prefix}station-{suffix}", router=f"{prefix}router-a-{suffix}",
        router_b=f"{prefix}router-b-{suffix}", site=f"{prefix}site-{suffix}",
        station_ip=f"{net}.2", router_station_ip=f"{net}.1",
        router_a_link_ip=f"{net}.5", router_b_link_ip=f"{net}.6",
        router_site_ip=f"{net}.9", site_ip=f"{net}.10",
    )
    return _make_namespaces(topo, [
        (topo.router, "to-station", topo.router_station_ip, topo.station, "to-router", topo.station_ip),
        (topo.router, "to-b", topo.router_a_link_ip, topo.router_b, "to-a", topo.router_b_link_ip),
        (topo.router_b, "to-site", topo.router_site_ip, topo.site, "to-router", topo.site_ip),
    ])


# ---------------------------------------------------------------------------
# A deployment's files, made the way the README's "Across networks" section tells an operator to
# ---------------------------------------------------------------------------
REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
TOOLS = Path(__file__).resolve().parents[1] / "tools"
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


# ---------------------------------------------------------------------------
# Reading the JSON lines of a tool running in a namespace
# ---------------------------------------------------------------------------
class JsonLines:
    """Collects the JSON lines a subprocess prints, in a thread, each with its arrival time."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.lines: list[dict] = []
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            try:
                doc = json.loads(raw)
            except ValueError:
                continue
            with self._changed:
                self.lines.append(doc)
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def wait_for(self, predicate, timeout_s: float) -> dict | None:
        """The first line (from the start) for which ``predicate`` holds, waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._changed:
            while True:
                for doc in self.lines[seen:]:
                    if predicate(doc):
                        return doc
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._thread.is_alive()):
                    return None
                self._changed.wait(min(left, 0.1))

    def snapshot(self) -> list[dict]:
        with self._changed:
            return list(self.lines)


# ---------------------------------------------------------------------------
# Processes of the system inside the namespaces
# ---------------------------------------------------------------------------
VENV_BIN = Path(sys.executable).parent
TLS_PORT = 7448  # deploy/router-secure.json5: tls/[::]:7448 and quic/[::]:7448
TCP_PORT = 7447  # deploy/router-secure.json5: tcp/127.0.0.1:7447


def start_router(topo: Topology, deployment: Deployment, log: Path, timeout_s: float = 10.0,
                 ns: str | None = None, config: Path | None = None, probe_ip: str | None = None,
                 extra: tuple[str, ...] = ()) -> subprocess.Popen:
    """``hmi-router --config <config> <extra>`` in namespace ``ns``, once it listens on TLS at
    ``probe_ip`` (default: the deployment's router config in the router namespace, probed at the
    station's side)."""
    ns, config = ns or topo.router, config or deployment.router_config
    with open(log, "ab") as out:
        proc = topo.popen(ns, str(VENV_BIN / "hmi-router"), "--config", str(config), *extra,
                          stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"hmi-router exited with {proc.returncode}: {log.read_text()[-2000:]}")
        if connect_error(topo, ns, probe_ip or topo.router_station_ip, TLS_PORT) == "ok":
            return proc
        time.sleep(0.1)
    raise TimeoutError(f"hmi-router not listening on TLS port {TLS_PORT} after {timeout_s} s")


def tool(topo: Topology, ns: str, name: str, *args: str, log: Path | None = None) -> tuple[subprocess.Popen, JsonLines]:
    """Run ``tests/tools/<name>.py`` inside ``ns``; its JSON stdout lines are collected."""
    err = open(log, "ab") if log else subprocess.DEVNULL
    proc = topo.popen(ns, sys.executable, str(TOOLS / f"{name}.py"), *args,
                      stdout=subprocess.PIPE, stderr=err, text=True)
    if log:
        err.close()
    return proc, JsonLines(proc)


def connect_error(topo: Topology, ns: str, host: str, port: int) -> str:
    """Try a TCP connection from ``ns``: ``"ok"`` or the errno name (ENETUNREACH, ECONNREFUSED...)."""
    probe = (
        "import errno, socket, sys\n"
        "try:\n"
        f"    socket.create_connection(({host!r}, {port}), timeout=2).close(); print('ok')\n"
        "except OSError as e:\n"
        "    print(errno.errorcode.get(e.errno, 'timeout') if e.errno else 'timeout')\n"
    )
    return topo.run(ns, sys.executable, "-c", probe).stdout.strip()


# ---------------------------------------------------------------------------
# pytest fixtures (import them into a test module to use them)
# ---------------------------------------------------------------------------
def _namespaces_for_module(make):
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    topo = make()
    try:
        yield topo
    finally:
        problems = topo.remove()
        left = set(_ip("netns", "list").stdout.split()) & set(topo.namespaces)
        assert not left, f"namespaces not removed: {left}"
        if problems:
            print("netns teardown:", "; ".join(problems))


@pytest.fixture(scope="module")
def topology():
    """Fresh station/router/site namespaces for one test module; always removed after it."""
    yield from _namespaces_for_module(make_topology)


@pytest.fixture(scope="module")
def deployment(topology, tmp_path_factory):
    """Certificates for both router addresses, fresh passwords, the router config."""
    return make_deployment(tmp_path_factory.mktemp("deployment"),
                           (topology.router_station_ip, topology.router_site_ip))


@pytest.fixture(scope="module")
def linked_topology():
    """Fresh station / router A / router B / site namespaces (prefix ``hmi17-``)."""
    yield from _namespaces_for_module(lambda: make_linked_topology("hmi17-"))


@pytest.fixture(scope="module")
def linked_deployment(linked_topology, tmp_path_factory):
    """Both routers' certificates, users and configs; router B links to A over TLS."""
    t = linked_topology
    return make_linked_deployment(tmp_path_factory.mktemp("linked"), (t.router_station_ip, t.router_a_link_ip),
                                  (t.router_site_ip,), f"tls/{t.router_a_link_ip}:{TLS_PORT}")
