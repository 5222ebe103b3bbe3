"""Ray nodes started by ``ray start`` on this machine, for the tests and the benchmark that need a real cluster: a
head with the dashboard and the Jobs API, worker nodes, a node killed. Apart from the test session's local Ray and
from any other Ray here: free ports picked for every fixed-port server, a temp dir per node, a token of its own
(token authentication on), a small object store. A node's processes are found by its temp dir (on their command
lines) and their descendants, and ended by pid: never ``ray stop``, which ends every Ray on the machine, other
users' included.

**Loopback.** A single-node cluster (``loopback=True``) serves the loopback interface only: node address
127.0.0.1 and ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` in every process's environment (``factory/core/ray_connect.py``).
Ray 2.60 allows no more nodes that way: ``ray start --address=…`` refuses to start a worker node while that flag
is off ("Multi-node Ray clusters are not supported on Windows and OSX"), and with it on, Ray replaces the address
127.0.0.1 by the machine's routable one for the worker's own address and for the head's. (Another loopback
address, 127.0.0.2, is kept as given, but then the GCS and raylet bind every interface, as measured with
/proc/net/tcp.) So a cluster of several nodes runs as a real one does, on the machine's routable address, with its
servers bound to every interface and the token as the barrier, for as long as a test or benchmark runs.

Processes started with :attr:`LocalCluster.env` (drivers, ``ray job submit``, ``factory``) join it; that
environment puts this interpreter's folder first on PATH, as an activated virtual environment would on a node, so
a Ray Job's entrypoint finds ``python`` and ``factory`` of the installation that runs Ray.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")  # the ray command of this environment (not resolved: a venv's link)
START_TIMEOUT_S = 240  # one `ray start` on a loaded 2-core machine (about 30 s is usual)
STOP_GRACE_S = 10  # SIGTERM, then SIGKILL
OBJECT_STORE_BYTES = 100 * 2**20  # per node, in /dev/shm: the jobs here move kilobytes


@dataclass(frozen=True)
class Node:
    """One node: its Ray node id (hex, as ``ray.get_runtime_context().get_node_id()`` and shard manifests give)
    and its temp dir (every process of the node names it on its command line)."""

    name: str
    node_id: str
    temp_dir: Path
    head: bool


def free_ports(count: int) -> list[int]:
    """``count`` distinct TCP ports free on loopback now (held open together while picked, so never equal)."""
    socks = [socket.socket() for _ in range(count)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def routable_address() -> str:
    """This machine's address towards other hosts, as Ray chooses it (the source address of a route to a public
    address; no packet is sent), or 127.0.0.1 where there is none."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("8.8.8.8", 53))
            return s.getsockname()[0]
        except OSError:
            return "127.0.0.1"


def node_processes(temp_dir: Path) -> set[int]:
    """The pids of every process of the node whose temp dir is ``temp_dir``: those naming it on their command line
    (GCS, raylet, agents, dashboard, monitors) and everything below them (workers, whose command line Ray rewrites
    to ``ray::…``)."""
    marker = re.compile(re.escape(str(temp_dir)).encode() + rb"(?![\w.-])")
    parents: dict[int, int] = {}
    roots = set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        parents[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
        if marker.search(cmdline):
            roots.add(int(entry))
    found = set(roots)
    grew = True
    while grew:
        below = {pid for pid, ppid in parents.items() if ppid in found} - found
        found |= below
        grew = bool(below)
    return found


def end_processes(pids: set[int], sig: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except OSError:  # already gone
            pass


class LocalCluster:
    """A Ray cluster of nodes on this machine, their temp dirs under ``root``/nodes (a short path: Ray's socket
    paths must stay under 107 bytes); loopback only or not (module docstring). :meth:`start_head` first, then
    :meth:`add_worker`; :meth:`stop` ends all of it (call it in a ``finally``; safe to call twice)."""

    def __init__(self, root: Path, loopback: bool) -> None:
        self.root = root
        self.loopback = loopback
        self.node_ip = "127.0.0.1" if loopback else routable_address()
        self.nodes: list[Node] = []
        self.gcs_address = ""
        self.dashboard_url = ""
        token = root / "auth_token"
        fd = os.open(token, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_hex(32))
        self.env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS" and not k.startswith("RAY_AUTH_")}
        self.env |= {
            "RAY_AUTH_MODE": "token",
            "RAY_AUTH_TOKEN_PATH": str(token),
            "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0" if loopback else "1",
            "PATH": f"{RAY.parent}{os.pathsep}{os.environ.get('PATH', '')}",
        }

    def _start(self, name: str, options: list[str], head: bool) -> Node:
        temp_dir = self.root / "nodes" / name
        temp_dir.mkdir(parents=True)
        (agent_port,) = free_ports(1)
        command = [
            str(RAY),
            "start",
            f"--node-ip-address={self.node_ip}",
            f"--temp-dir={temp_dir}",
            f"--object-store-memory={OBJECT_STORE_BYTES}",
            f"--dashboard-agent-listen-port={agent_port}",  # default 52365 on every node: one per node here
            "--min-worker-port=0",  # workers take ports the system picks, not 10002-19999 shared with other Rays
            "--max-worker-port=0",
            "--disable-usage-stats",
            *options,
        ]
        try:
            proc = subprocess.run(command, env=self.env, capture_output=True, text=True, timeout=START_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._end(temp_dir)
            raise RuntimeError(f"`ray start` of node {name} took over {START_TIMEOUT_S} s") from None
        if proc.returncode != 0:
            self._end(temp_dir)
            raise RuntimeError(f"`ray start` of node {name} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
        node = Node(name, _node_id(temp_dir), temp_dir, head)
        self.nodes.append(node)
        return node

    def start_head(self, num_cpus: int = 1) -> Node:
        """The head: GCS, dashboard and Jobs API on loopback ports of its own, Ray Client's server too."""
        gcs, dashboard, client = free_ports(3)
        node = self._start(
            "head",
            [
                "--head",
                f"--port={gcs}",
                "--dashboard-host=127.0.0.1",
                f"--dashboard-port={dashboard}",
                f"--ray-client-server-port={client}",
                f"--num-cpus={num_cpus}",
            ],
            head=True,
        )
        self.gcs_address = f"{self.node_ip}:{gcs}"
        self.dashboard_url = f"http://127.0.0.1:{dashboard}"
        return node

    def add_worker(self, num_cpus: int = 1) -> Node:
        """A worker node joined to the head (not in a loopback-only cluster: module docstring)."""
        if self.loopback:
            raise ValueError("Ray 2.60 starts no worker node beside a loopback-only head (see ray_nodes)")
        name = f"worker{sum(not n.head for n in self.nodes) + 1}"
        return self._start(name, [f"--address={self.gcs_address}", f"--num-cpus={num_cpus}"], head=False)

    def kill(self, node: Node) -> None:
        """End every process of ``node`` at once with SIGKILL: the node dies as a machine would."""
        end_processes(node_processes(node.temp_dir), signal.SIGKILL)

    def _end(self, temp_dir: Path) -> None:
        pids = node_processes(temp_dir)
        end_processes(pids, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        while pids and time.monotonic() < deadline:
            time.sleep(0.2)
            pids = node_processes(temp_dir)
        end_processes(pids, signal.SIGKILL)

    def stop(self) -> None:
        """End every node, workers first; what no node names (a failed start) by its temp dir too."""
        nodes = self.root / "nodes"
        temp_dirs = sorted(p for p in nodes.iterdir() if p.is_dir()) if nodes.is_dir() else []
        for temp_dir in sorted(temp_dirs, key=lambda p: p.name == "head"):
            self._end(temp_dir)


@contextmanager
def running_cluster(prefix: str, loopback: bool, workers: int = 0) -> Iterator[LocalCluster]:
    """A head and ``workers`` worker nodes of one CPU each, in a new short temp dir (Ray's socket paths must stay
    short), stopped by pid and removed however the caller ends."""
    root = Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))
    cluster = LocalCluster(root, loopback=loopback)
    try:
        cluster.start_head(num_cpus=1)
        for _ in range(workers):
            cluster.add_worker(num_cpus=1)
        yield cluster
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


def _node_id(temp_dir: Path, timeout_s: float = 30.0) -> str:
    """The node id of the node with ``temp_dir``: Ray names its per-node port files after it (written by the
    node's raylet as it starts: waited for)."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = {p.name.rsplit("_", 1)[1] for p in (temp_dir / "session_latest").glob("runtime_env_agent_port_*")}
        if len(found) == 1 or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    if len(found) != 1:
        raise RuntimeError(f"{temp_dir} holds {len(found)} node ids, expected one: {sorted(found)}")
    return found.pop()


def output_digests(out: Path) -> dict[str, object]:
    """What a job output holds, to compare runs byte for byte: each object record's sha256 and each committed
    shard's array records (dtype, shape, sha256), by id, after checking each shard's arrays against its records."""
    from factory.core.storage import OutputStore
    from factory.generation.tasks import valid_shard

    store = OutputStore(str(out))
    found: dict[str, object] = {}
    for path in sorted((out / "objects").glob("*.json")):
        found[path.stem] = json.loads(path.read_text())["sha256"]
    for path in sorted((out / "manifests").glob("*.json")):
        meta = json.loads(path.read_text())
        if valid_shard(store, meta["shard_id"], meta["format"]) is None:
            raise AssertionError(f"{path}: the shard's arrays do not match its manifest")
        found[meta["shard_id"]] = meta["arrays"]
    return found


def output_nodes(out: Path) -> dict[str, str]:
    """Which Ray node made each object record and shard of a job output (id -> node id), as they record it."""
    paths = sorted((out / "objects").glob("*.json")) + sorted((out / "manifests").glob("*.json"))
    return {p.stem: json.loads(p.read_text())["node"]["ray_node_id"] for p in paths}
