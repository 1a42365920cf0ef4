"""Two Linux network namespaces joined by a veth pair, for tests that run each half of a graph on a "host" of
its own and then cut the link between them or make it lossy; and a launcher (`locoman launch`) run inside one.

Needs root (CI runs as root), iproute2 (`ip`) and nftables (`nft`; deploy/setup.sh --dev installs it). The loss
is an nftables rule (`numgen random mod 100 < pct drop`, independent per packet, like `tc qdisc ... netem loss
pct%`) on each end's ingress: the machines this project runs on have a kernel built without sch_netem
(CONFIG_NET_SCH_NETEM is not set), so `tc ... netem` is not available there.

Names and addresses: namespaces `<prefix>-<side>-<pid>` (prefix from $LOCOMAN_NETNS_PREFIX, default
"locoman"), the two ends get the first two host addresses of $LOCOMAN_NETNS_SUBNET (default 10.212.0.0/24).
The veth ends are created inside the namespaces (never in the caller's), and everything is deleted on exit.

The test process stays outside both namespaces: it reaches a half's router over a unix socket
(`unixsock-stream/<path>`, a file, so it crosses network namespaces), the half's own traffic never leaves its
namespace, and the two halves talk only over the veth.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from locoman.launch import die_with_parent, enabled_services
from locoman.schemas.config import load_graph
from locoman.schemas.keys import Keys
from locoman.shell.roster import Roster

PREFIX = os.environ.get("LOCOMAN_NETNS_PREFIX", "locoman")
SUBNET = ipaddress.ip_network(os.environ.get("LOCOMAN_NETNS_SUBNET", "10.212.0.0/24"))


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def _nft(ns: str, script: str) -> None:
    r = subprocess.run(["ip", "netns", "exec", ns, "nft", "-f", "-"], input=script, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"nft in {ns}: {r.stderr.strip()}")


def missing() -> str:
    """Why namespaces cannot be made here ("" if they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    for tool, pkg in (("ip", "iproute2"), ("nft", "nftables")):
        if shutil.which(tool) is None:
            return f"`{tool}` not found (apt-get install {pkg}; deploy/setup.sh --dev does)"
    return ""


def _sweep() -> None:
    """Delete the namespaces of ours whose test process is gone (one killed by a timeout runs no teardown; its
    launchers die with it: NetnsHalf.launch)."""
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    for name in (line.split(maxsplit=1)[0] for line in r.stdout.splitlines() if line.strip()):
        head, _, pid = name.rpartition("-")
        if head.startswith(f"{PREFIX}-") and pid.isdigit() and not os.path.exists(f"/proc/{pid}"):
            subprocess.run(["ip", "netns", "del", name], capture_output=True)


class Link:
    """Two namespaces (`a`, `b`: side names such as "robot", "operator") joined by a veth pair; loopback up in
    both. A context manager: on exit (also on failure) the namespaces are deleted."""

    LOSS_TABLE = "locoman_loss"

    def __init__(self, a: str = "robot", b: str = "operator") -> None:
        why = missing()
        if why:
            raise RuntimeError(why)
        self.sides = (a, b)
        self.ns = {s: f"{PREFIX}-{s}-{os.getpid()}" for s in self.sides}
        self.dev = {a: "veth-a", b: "veth-b"}
        hosts = SUBNET.hosts()
        self.addr = {s: str(next(hosts)) for s in self.sides}
        self.made: list[str] = []

    def __enter__(self) -> Link:
        _sweep()
        try:
            a, b = self.sides
            for s in self.sides:
                _ip("netns", "add", self.ns[s])
                self.made.append(self.ns[s])
                _ip("-n", self.ns[s], "link", "set", "lo", "up")
            _ip("-n", self.ns[a], "link", "add", self.dev[a], "type", "veth", "peer", "name", self.dev[b],
                "netns", self.ns[b])
            for s in self.sides:
                _ip("-n", self.ns[s], "addr", "add", f"{self.addr[s]}/{SUBNET.prefixlen}", "dev", self.dev[s])
                _ip("-n", self.ns[s], "link", "set", self.dev[s], "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self.made.clear()

    def argv(self, side: str, cmd: list[str]) -> list[str]:
        """`cmd` run inside `side`'s namespace."""
        return ["ip", "netns", "exec", self.ns[side], *cmd]

    def python(self, side: str, code: str, *args: str, timeout: float = 60.0) -> str:
        """Run `code` with this interpreter inside `side`'s namespace; its stdout (RuntimeError if it fails)."""
        r = subprocess.run(self.argv(side, [sys.executable, "-c", code, *args]), capture_output=True, text=True,
                           timeout=timeout)
        if r.returncode != 0:
            raise RuntimeError(f"python in {self.ns[side]} failed ({r.returncode}):\n{r.stderr}")
        return r.stdout

    # ---- faults --------------------------------------------------------------------------------------
    def down(self, side: str | None = None) -> None:
        """Cut the link: `ip link set <veth> down` (on `side`'s end; default the first side's). A veth's peer
        loses its carrier with it, so nothing crosses either way."""
        s = side or self.sides[0]
        _ip("-n", self.ns[s], "link", "set", self.dev[s], "down")

    def up(self, side: str | None = None) -> None:
        s = side or self.sides[0]
        _ip("-n", self.ns[s], "link", "set", self.dev[s], "up")

    def loss(self, percent: int) -> None:
        """Drop `percent` % of the packets arriving at each end (so of each direction), each independently."""
        if not 0 < percent < 100:
            raise ValueError(f"loss percent must be in 1..99, got {percent}")
        for s in self.sides:
            _nft(self.ns[s], f"table netdev {self.LOSS_TABLE} {{\n  chain ingress {{\n"
                             f'    type filter hook ingress device "{self.dev[s]}" priority 0; policy accept;\n'
                             f"    numgen random mod 100 < {percent} drop\n  }}\n}}\n")

    def clear_loss(self) -> None:
        for s in self.sides:
            _nft(self.ns[s], f"delete table netdev {self.LOSS_TABLE}\n")


class NetnsHalf:
    """`locoman launch GRAPH --host HOST --quiet` run inside a namespace, its output in a log file; wait_up()
    returns once every service it places on HOST shows its liveliness token to an observer (a session of the
    test, outside the namespace, linked to this half's router over a unix socket)."""

    def __init__(self, link: Link, side: str, graph_file: Path, host: str, log: Path) -> None:
        self.link, self.side, self.host, self.log_path = link, side, host, log
        self.graph = load_graph(graph_file)
        self.names = enabled_services(self.graph, host)
        self.keys = Keys(self.graph.robot)
        self.cmd = link.argv(side, [sys.executable, "-m", "locoman.cli", "launch", str(graph_file), "--host", host,
                                    "--quiet"])
        self.popen: subprocess.Popen | None = None

    def launch(self) -> None:
        """Start the launcher (returns at once; see wait_up)."""
        self._log = open(self.log_path, "w")  # noqa: SIM115 (closed in stop)
        # SIGTERM to the launcher if this process dies (a pytest killed by a timeout leaked both halves' graphs)
        self.popen = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True,
                                      env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=die_with_parent)

    def wait_up(self, observer: zenoh.Session, timeout: float) -> None:
        """Until every service this half places on its host shows its liveliness token to `observer`."""
        assert self.popen is not None, "launch() first"
        roster = Roster(observer, self.keys)
        deadline = time.monotonic() + timeout
        try:
            with roster.changed:
                while not set(self.names) <= roster.up:
                    if self.popen.poll() is not None or time.monotonic() > deadline:
                        raise AssertionError(f"the {self.host} half did not start (up: {sorted(roster.up)}, "
                                             f"want {self.names}):\n{self.logs()}")
                    roster.changed.wait(0.1)
        finally:
            roster.close()

    def check(self) -> None:
        """AssertionError with the log if the launcher has exited."""
        if self.popen is not None and self.popen.poll() is not None:
            raise AssertionError(f"the {self.host} half's launcher exited ({self.popen.returncode}):\n{self.logs()}")

    def logs(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def stop(self, timeout: float = 30.0) -> None:
        """Ctrl-C to the launcher (it stops its services in order); killed (the launcher's children then get
        SIGTERM from the kernel: PR_SET_PDEATHSIG) if it has not stopped within `timeout`."""
        if self.popen is None:
            return
        if self.popen.poll() is None:
            os.killpg(self.popen.pid, signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait()
        self._log.close()
        self.popen = None
