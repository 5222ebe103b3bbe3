"""What a local Ray started by :func:`factory.core.ray_connect.connect_ray` exposes, on a real Ray that this file starts
and stops in a subprocess of its own (apart from the session's ``ray_session``): every TCP socket its processes
listen on is on loopback, nothing answers on the machine's routable address, and a client without the cluster's
token is refused by Ray's token authentication while one with it joins. Sockets are found by pid from /proc. The
token file's mode is checked without Ray."""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from factory.core.ray_connect import is_loopback, private_token_file

REPO = Path(__file__).resolve().parent.parent

pytestmark = [pytest.mark.ray, pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")]

START_TIMEOUT_S = 90  # the subprocess's Ray up, a task and an actor run
CLIENT_TIMEOUT_S = 60  # one client's attempt to join
STOP_TIMEOUT_S = 60

# The Ray this file tests: the factory's local Ray, a task and an actor run so that workers listen too; it stays
# up until its stdin closes.
HOLDER = textwrap.dedent(
    """
    import json, os, sys
    import ray
    from ray._private import ray_constants
    from factory.core.ray_connect import connect_ray

    _, started = connect_ray(None, 1)

    @ray.remote
    def pid():
        return os.getpid()

    @ray.remote
    class Actor:
        def pid(self):
            return os.getpid()

    actor = Actor.remote()
    info = {
        "started": started,
        "gcs": ray.get_runtime_context().gcs_address,
        "node_ip": ray.util.get_node_ip_address(),
        "flag_restored": ray_constants.ENABLE_RAY_CLUSTER,
        "worker_pids": [ray.get(pid.remote(), timeout=60), ray.get(actor.pid.remote(), timeout=60)],
    }
    with open(sys.argv[1] + ".tmp", "w") as f:
        json.dump(info, f)
    os.replace(sys.argv[1] + ".tmp", sys.argv[1])
    sys.stdin.read()
    ray.shutdown()
    """
)

# A client: joins the cluster at argv[1] and runs a task, or prints why not.
CLIENT = textwrap.dedent(
    """
    import sys, traceback
    import ray
    try:
        ray.init(address=sys.argv[1], log_to_driver=False, configure_logging=False)
        print("JOINED", ray.get(ray.remote(lambda: 41 + 1).remote(), timeout=30), flush=True)
        ray.shutdown()
    except Exception as exc:
        print("REFUSED", "".join(traceback.format_exception(exc)), flush=True)
    """
)


@dataclass(frozen=True)
class Listener:
    pid: int
    program: str
    host: str
    port: int


@dataclass(frozen=True)
class LocalRay:
    pid: int
    info: dict
    gcs_host: str
    gcs_port: int


def descendants(root: int) -> dict[int, str]:
    """``root`` and every process below it: pid -> its program (first word of the command line)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry))
    found: dict[int, str] = {}
    todo = [root]
    while todo:
        pid = todo.pop()
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        found[pid] = argv[0].decode(errors="replace")
        todo += children.get(pid, [])
    return found


def _proc_net_address(hex_ip: str) -> str:
    raw = bytes.fromhex(hex_ip)  # 32-bit words in host (little-endian) order
    words = b"".join(struct.pack("<I", int.from_bytes(raw[i : i + 4], "big")) for i in range(0, len(raw), 4))
    return socket.inet_ntop(socket.AF_INET if len(raw) == 4 else socket.AF_INET6, words)


def listening_inodes() -> dict[int, tuple[str, int]]:
    """Socket inode -> (address, port) of every listening TCP socket in this network namespace."""
    found = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A":  # TCP_LISTEN
                continue
            hex_ip, hex_port = fields[1].split(":")
            found[int(fields[9])] = (_proc_net_address(hex_ip), int(hex_port, 16))
    return found


def listeners(pids: dict[int, str]) -> list[Listener]:
    """The listening TCP sockets that the processes ``pids`` hold open."""
    inodes = listening_inodes()
    found = []
    for pid, program in pids.items():
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:[") and int(target[8:-1]) in inodes:
                host, port = inodes[int(target[8:-1])]
                found.append(Listener(pid, program, host, port))
    return found


def routable_address() -> str | None:
    """This machine's address towards other hosts (no packet is sent), or None where it has only loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("198.51.100.1", 9))  # TEST-NET-2, as Ray picks its address: only the route is looked up
            address = s.getsockname()[0]
        except OSError:
            return None
    return None if is_loopback(address) or address == "0.0.0.0" else address


def _stop(proc: subprocess.Popen, pids: dict[int, str]) -> None:
    """Close the holder's stdin (it shuts Ray down), then end by pid whatever of that tree is left."""
    try:
        proc.stdin.close()
        proc.wait(timeout=STOP_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired):
        proc.kill()
        proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    left = still_running(pids)
    while left and time.monotonic() < deadline:
        time.sleep(0.5)
        left = still_running(pids)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


def still_running(pids: dict[int, str]) -> dict[int, str]:
    """Of ``pids`` (pid -> program), those still running the same program."""
    alive = {}
    for pid, program in pids.items():
        try:
            argv0 = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if argv0 == program:
            alive[pid] = program
    return alive


@pytest.fixture(scope="module")
def local_ray(tmp_path_factory):
    work = tmp_path_factory.mktemp("ray-security")
    info_file = work / "info.json"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    with open(work / "holder.log", "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-c", HOLDER, str(info_file)],
            cwd=REPO,
            env=env,
            stdin=subprocess.PIPE,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    seen: dict[int, str] = {}
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not info_file.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = (work / "holder.log").read_text(errors="replace")[-3000:]
                pytest.fail(f"the local Ray did not come up (exit {proc.poll()}):\n{tail}")
            time.sleep(0.2)
        info = json.loads(info_file.read_text())
        host, _, port = info["gcs"].rpartition(":")
        seen = descendants(proc.pid)
        yield LocalRay(proc.pid, info, host.strip("[]"), int(port))
        seen.update(descendants(proc.pid))
    finally:
        _stop(proc, seen)


def test_local_ray_keeps_the_loopback_node_address(local_ray):
    info = local_ray.info
    assert info["started"] is True
    assert info["node_ip"] == "127.0.0.1"
    assert local_ray.gcs_host == "127.0.0.1"
    assert info["flag_restored"] is True  # Ray's flag cleared only while the local Ray started


def test_every_listening_socket_of_the_local_ray_is_on_loopback(local_ray):
    procs = descendants(local_ray.pid)
    found = listeners(procs)
    programs = {Path(x.program).name for x in found}
    pids = {x.pid for x in found}
    # Not vacuous: the GCS, the raylet, the driver, the workers and the runtime-env agent were all seen listening.
    assert local_ray.gcs_port in {x.port for x in found if Path(x.program).name == "gcs_server"}, found
    assert "raylet" in programs, found
    assert local_ray.pid in pids, found
    assert set(local_ray.info["worker_pids"]) <= pids, found
    assert any(x.program == "ray::RuntimeEnvAgent" for x in found), found
    exposed = [x for x in found if not is_loopback(x.host)]
    assert not exposed, f"listening beyond loopback: {exposed}"


def test_nothing_answers_on_the_routable_address(local_ray):
    address = routable_address()
    if address is None:
        pytest.skip("this machine has no address beyond loopback")
    for listener in listeners(descendants(local_ray.pid)):
        with pytest.raises(OSError):
            socket.create_connection((address, listener.port), timeout=2).close()


def _client(address: str, env: dict[str, str]) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", CLIENT, address],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=CLIENT_TIMEOUT_S,
    )
    return proc.stdout + proc.stderr


def _client_env(**extra: str) -> dict[str, str]:
    """This environment without any Ray address or token settings; 127.0.0.1 kept as given (Ray would rewrite it
    to the routable address, where this Ray does not listen); Ray's connection retries cut to two."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH_") and k != "RAY_ADDRESS"}
    env |= {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_NUM_REDIS_GET_RETRIES": "2", **extra}
    return env


REFUSAL = "InvalidAuthToken: Authentication token is missing or incorrect"


def test_a_client_without_the_token_is_refused(local_ray, tmp_path):
    home = tmp_path / "empty-home"
    home.mkdir()
    out = _client(f"127.0.0.1:{local_ray.gcs_port}", _client_env(HOME=str(home)))
    assert "JOINED" not in out, out
    assert "REFUSED" in out and "ray.exceptions.AuthenticationError" in out and REFUSAL in out, out
    assert not (home / ".ray" / "auth_token").exists()  # a client never makes one up


def test_a_client_with_another_token_is_refused(local_ray, tmp_path):
    home = tmp_path / "empty-home"
    home.mkdir()
    env = _client_env(HOME=str(home), RAY_AUTH_MODE="token", RAY_AUTH_TOKEN="0" * 32)
    out = _client(f"127.0.0.1:{local_ray.gcs_port}", env)
    assert "JOINED" not in out, out
    assert "REFUSED" in out and REFUSAL in out, out


def test_a_client_with_the_token_joins(local_ray):
    given = {k: os.environ[k] for k in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH") if k in os.environ}
    out = _client(f"127.0.0.1:{local_ray.gcs_port}", _client_env(RAY_AUTH_MODE="token", **given))
    assert "JOINED 42" in out, out


def test_the_local_ray_token_file_is_private(local_ray):
    if os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH"):
        pytest.skip("the token comes from the environment here")
    assert (Path.home() / ".ray" / "auth_token").stat().st_mode & 0o077 == 0


@pytest.fixture
def token_home(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("RAY_AUTH_TOKEN", raising=False)
    monkeypatch.delenv("RAY_AUTH_TOKEN_PATH", raising=False)
    return tmp_path


def test_a_missing_token_file_is_made_owner_only(token_home):
    path = private_token_file()
    assert path == token_home / ".ray" / "auth_token"
    assert path.stat().st_mode & 0o777 == 0o600
    assert (token_home / ".ray").stat().st_mode & 0o077 == 0
    token = path.read_text()
    assert len(token) == 64 and int(token, 16) > 0  # Ray's format: 32 random bytes in hex
    assert private_token_file() == path and path.read_text() == token  # kept, never replaced


def test_a_readable_token_file_is_narrowed_and_kept(token_home):
    path = token_home / ".ray" / "auth_token"
    path.parent.mkdir()
    path.write_text("ab" * 32)
    path.chmod(0o644)
    assert private_token_file() == path
    assert path.stat().st_mode & 0o777 == 0o600 and path.read_text() == "ab" * 32


def test_a_token_from_the_environment_is_left_alone(token_home, monkeypatch):
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token_home / "elsewhere"))
    assert private_token_file() is None
    assert not (token_home / ".ray").exists()


def _factory_join(address: str, env: dict[str, str], out: Path) -> subprocess.CompletedProcess:
    """`factory run` of the smoke job joining ``address`` with ``env`` (no RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER:
    as a user's shell has it)."""
    env = {k: v for k, v in env.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    command = [sys.executable, "-m", "factory", "run", "smoke", "--out", str(out), "--address", address]
    return subprocess.run(
        [*command, "--no-progress", "--set", "objects.count=1", "--set", "camera.images_per_stable_pose=1"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=CLIENT_TIMEOUT_S * 3,
    )


def test_factory_names_the_missing_and_the_wrong_token_and_writes_nothing(local_ray, tmp_path):
    home = tmp_path / "empty-home"
    home.mkdir()
    address = f"127.0.0.1:{local_ray.gcs_port}"
    missing = _factory_join(address, _client_env(HOME=str(home)), tmp_path / "a")
    assert missing.returncode == 5, missing.stderr
    assert "uses token authentication and this process sent no token: set RAY_AUTH_MODE=token" in missing.stderr
    wrong = _factory_join(
        address, _client_env(HOME=str(home), RAY_AUTH_MODE="token", RAY_AUTH_TOKEN="0" * 32), tmp_path / "b"
    )
    assert wrong.returncode == 5, wrong.stderr
    assert "holds another token than this process's" in wrong.stderr
    assert not (tmp_path / "a" / "job.json").exists() and not (tmp_path / "b" / "job.json").exists()


def test_factory_joins_a_loopback_only_ray_at_its_loopback_address(local_ray, tmp_path):
    """Ray would rewrite 127.0.0.1 to the routable address, where this Ray does not listen, and retry there."""
    given = {k: os.environ[k] for k in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH") if k in os.environ}
    joined = _factory_join(
        f"127.0.0.1:{local_ray.gcs_port}", _client_env(RAY_AUTH_MODE="token", **given), tmp_path / "job"
    )
    assert joined.returncode == 0, joined.stderr
    assert json.loads((tmp_path / "job" / "ledger.json").read_text())["totals"]["objects"]["done"] == 1
