"""Three network namespaces for the across-networks tests (issue 6).

Topology, made fresh by :func:`make_topology` and removed by :meth:`Topology.remove`::

    station ns                 router ns                       site ns
    to-router 10.N.M.2/30 ─── to-station 10.N.M.1/30
                               to-site    10.N.M.5/30 ───── to-router 10.N.M.6/30

Both ends of each veth pair are created inside test namespaces (never in the
host's namespace), the 10.x addresses exist only there, and the router namespace
does not forward IP packets: station and site reach each other only through the
Zenoh router process. Each namespace also has its own loopback.

Needs root and iproute2's ``ip netns``; :func:`unavailable_reason` says why not.

Also here: :func:`make_deployment` (certificates from ``deploy/make-certs.sh``, fresh
passwords, configs from the shipped ``deploy/*.json5``), :func:`start_router` and
:func:`tool` (processes inside a namespace), :class:`JsonLines` (their output), and
the pytest fixtures ``topology`` and ``deployment`` (module-scoped; the namespaces and
every process started in them are removed even when a test fails).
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
    def namespaces(self) -> tuple[str, str, str]:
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


def make_topology() -> Topology:
    """Create the station, router and site namespaces and their two links.

    Names carry a random suffix (several runs may share the machine); addresses are
    two /30 subnets of a random 10.N.M.0/29. On any error everything made so far is
    removed before the error propagates.
    """
    suffix = uuid.uuid4().hex[:8]
    n, m = random.randint(1, 254), random.randrange(0, 256, 8)
    net = f"10.{n}.{m}"
    topo = Topology(
        station=f"hmi-station-{suffix}",
        router=f"hmi-router-{suffix}",
        site=f"hmi-site-{suffix}",
        station_ip=f"{net}.2",
        router_station_ip=f"{net}.1",
        router_site_ip=f"{net}.5",
        site_ip=f"{net}.6",
    )
    created = []
    try:
        for ns in topo.namespaces:
            _check(_ip("netns", "add", ns))
            created.append(ns)
            _check(_ip("-n", ns, "link", "set", "lo", "up"))
        _check(_ip("-n", topo.router, "link", "add", "to-station", "type", "veth",
                   "peer", "name", "to-router", "netns", topo.station))
        _check(_ip("-n", topo.router, "link", "add", "to-site", "type", "veth",
                   "peer", "name", "to-router", "netns", topo.site))
        for ns, dev, addr in (
            (topo.router, "to-station", topo.router_station_ip),
            (topo.station, "to-router", topo.station_ip),
            (topo.router, "to-site", topo.router_site_ip),
            (topo.site, "to-router", topo.site_ip),
        ):
            _check(_ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev))
            _check(_ip("-n", ns, "link", "set", dev, "up"))
        topo.write_sysctl(topo.router, "net/ipv4/ip_forward", "0")
    except BaseException:
        for ns in created:
            _ip("netns", "del", ns)
        raise
    return topo


# ---------------------------------------------------------------------------
# A deployment's files, made the way the README's "Across networks" section tells an operator to
# ---------------------------------------------------------------------------
REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
TOOLS = Path(__file__).resolve().parent / "tools"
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


def make_deployment(directory: Path, router_ips: tuple[str, ...]) -> Deployment:
    """Run ``deploy/make-certs.sh`` for ``router_ips``, write a dictionary with fresh
    passwords and the router config from ``deploy/router-secure.json5``."""
    certs = directory / "certs"
    made = subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), "-o", str(certs), *router_ips],
                          capture_output=True, text=True, timeout=60)
    if made.returncode != 0:
        raise RuntimeError(f"make-certs.sh failed: {made.stderr}")
    passwords = {user: secrets.token_urlsafe(12) for user in USERS}
    users_file = directory / "users.txt"
    users_file.write_text("".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    cfg = json5.loads((DEPLOY / "router-secure.json5").read_text())
    cfg["transport"]["link"]["tls"] = {"listen_certificate": str(certs / "router.pem"),
                                       "listen_private_key": str(certs / "router.key")}
    cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(users_file)
    router_config = directory / "router.json5"
    router_config.write_text(json.dumps(cfg, indent=2))
    return Deployment(directory, router_ips, passwords, router_config)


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


def start_router(topo: Topology, deployment: Deployment, log: Path, timeout_s: float = 10.0) -> subprocess.Popen:
    """``hmi-router --config <router config>`` in the router namespace, once it listens."""
    with open(log, "ab") as out:
        proc = topo.popen(topo.router, str(VENV_BIN / "hmi-router"), "--config", str(deployment.router_config),
                          stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"hmi-router exited with {proc.returncode}: {log.read_text()[-2000:]}")
        if connect_error(topo, topo.router, topo.router_station_ip, TLS_PORT) == "ok":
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
@pytest.fixture(scope="module")
def topology():
    """Fresh station/router/site namespaces for one test module; always removed after it."""
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    topo = make_topology()
    try:
        yield topo
    finally:
        problems = topo.remove()
        left = set(_ip("netns", "list").stdout.split()) & set(topo.namespaces)
        assert not left, f"namespaces not removed: {left}"
        if problems:
            print("netns teardown:", "; ".join(problems))


@pytest.fixture(scope="module")
def deployment(topology, tmp_path_factory):
    """Certificates for both router addresses, fresh passwords, the router config."""
    return make_deployment(tmp_path_factory.mktemp("deployment"),
                           (topology.router_station_ip, topology.router_site_ip))
