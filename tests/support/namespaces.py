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
The deployments' files are :mod:`tests.support.deployment`'s, the processes started in the
namespaces :mod:`tests.support.processes`', the fixtures ``tests/network/conftest.py``'s.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import uuid
from dataclasses import dataclass, field

IP = shutil.which("ip")


def _ip(*args: str, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
    return subprocess.run([IP or "ip", *args], capture_output=True, text=True, timeout=timeout_s)


def listed() -> set[str]:
    """What ``ip netns list`` shows (the namespaces' names among its words)."""
    return set(_ip("netns", "list").stdout.split())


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
            if deleted.returncode != 0 and ns in listed():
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
