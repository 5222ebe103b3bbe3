"""Joining Ray: the one this process already joined, a cluster at an address, or a new local Ray on loopback.

**Which Ray (Ray's own convention).** An explicit address (``--address``, or the job spec's ``scheduler.address``)
comes first, then the environment variable ``RAY_ADDRESS``, then a new local Ray. Ray sets ``RAY_ADDRESS`` in
the environment of a Ray Job's entrypoint (``ray job submit``) to the GCS address of the job's cluster, so a
submitted ``factory run`` joins that cluster with no flag instead of starting a second, single-node Ray beside
it. Errors name the source of the address (:func:`resolve_address`).

**A local Ray listens on loopback only.** Ray rewrites a node address of 127.0.0.1 to the machine's routable
address, on purpose, unless ``ray_constants.ENABLE_RAY_CLUSTER`` is false (environment variable
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``, read once at import), and the node address decides what its servers bind;
there is no documented option for the bind address. So :func:`connect_ray` clears ``ENABLE_RAY_CLUSTER`` for the
``ray.init`` call that starts the local Ray only (:func:`_loopback_only`), restores it afterwards, and logs a
warning when a future Ray chooses another node address anyway. ``tests/test_ray_security.py`` checks the sockets
of such a Ray by pid; ARCHITECTURE.md ("Ray on loopback") has what each setting binds, as measured.

A side effect of Ray's rewriting: another process on this machine cannot join a loopback-only Ray with
``ray.init(address="127.0.0.1:<port>")`` (it is rewritten to the routable address, where nothing listens, and
retried for minutes) unless it too runs with ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``. So :func:`connect_ray`
joins an address on loopback (given, or the one ``auto`` finds: a head started with that flag and
``--node-ip-address=127.0.0.1``) with the flag cleared, as it starts its own (workers are given the GCS address
by the raylet).

**Token authentication** stays on: a new local Ray enables it (``RAY_AUTH_MODE=token`` in this process and its
children) with the token of ``RAY_AUTH_TOKEN``, of the file ``RAY_AUTH_TOKEN_PATH`` names, or of
``~/.ray/auth_token``. Ray 2.60 writes that file, when missing, with the process's umask (mode 0644 here: readable
by every local user who can reach it); :func:`private_token_file` makes it first with mode 0600, or narrows an
existing one to 0600, and leaves the sources the environment names to their owner. A client without the token, or
with another one, is refused by the GCS (``InvalidAuthToken: Authentication token is missing or incorrect``).
Joining a cluster at an explicit ``address`` sends the token only when ``RAY_AUTH_MODE=token`` is set in the
environment (``address="auto"`` enables it when a token file exists): see ``deploy/README.md``, "Security".
A missing or wrong token is otherwise reported by ``ray.init`` only as "Failed to connect" after about 25 s, the
cause in Ray's log lines: :func:`check_authenticates` asks the GCS once first and names it.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import secrets
import socket
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

from factory.core import numerics, stopping
from factory.core.errors import Unavailable

CONNECT_TIMEOUT_S = 10.0  # to reach a cluster's address before Ray is asked to join it
LOOPBACK = "127.0.0.1"
ADDRESS_ENV = "RAY_ADDRESS"  # Ray's own variable: set by Ray inside a Ray Job, or by the user

logger = logging.getLogger(__name__)


class RayUnavailable(Unavailable, RuntimeError):
    """Ray could not be started or reached; the message names the address."""


def resolve_address(address: str | None) -> tuple[str | None, str]:
    """(the address to join, where it came from): ``address`` when given (source ``"address"``), else a non-empty
    ``RAY_ADDRESS`` (source ``"RAY_ADDRESS"``), else (None, ``"local"``): start a local Ray."""
    if address:
        return address, "address"
    from_env = os.environ.get(ADDRESS_ENV, "").strip()
    if from_env:
        return from_env, ADDRESS_ENV
    return None, "local"


def _named(address: str, source: str) -> str:
    """How errors name an address: quoted, with the variable it came from when it was not given explicitly."""
    return f"{address!r}" + (f" (from {source})" if source == ADDRESS_ENV else "")


def check_reachable(address: str, source: str = "address") -> None:
    """Refuse at once a ``host:port`` or ``ray://host:port`` where nothing listens: ``ray.init`` would retry for
    about a quarter of an hour. ``auto`` (and any other form) is left to Ray, which fails quickly. ``source``
    (see :func:`resolve_address`) is named in the error."""
    target = address.removeprefix("ray://")
    if (target == address and "://" in address) or ":" not in target:
        return
    host, _, port = target.rpartition(":")
    if not port.isdigit() or not host:
        raise RayUnavailable(
            f"{_named(address, source)} is not a Ray address: expected auto, ray://host:10001 or host:port"
        )
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise RayUnavailable(
            f"cannot join the Ray cluster at {_named(address, source)}: "
            f"nothing answers at {host}:{port} ({exc.strerror or exc})"
        ) from None


def check_address(address: str | None) -> None:
    """Refuse at once, without joining, the address :func:`connect_ray` would join (``address``, else
    ``RAY_ADDRESS``) when it is malformed or nothing answers there (:func:`check_reachable`); no address: nothing
    to check."""
    target, source = resolve_address(address)
    if target:
        check_reachable(target, source)


def check_authenticates(address: str, source: str = "address") -> None:
    """Refuse at once a cluster at ``host:port`` that refuses this process's credentials: ``ray.init`` would retry
    for about 25 s and then say only "Failed to connect", the cause in Ray's log lines alone. One GCS client is
    made and dropped (Ray's own class; a Ray without it is left to ``ray.init``). Other errors are left to
    ``ray.init`` too, which reports them as it always has."""
    import ray

    try:
        from ray._raylet import GcsClient  # type: ignore[attr-defined]  # a Cython module: no stubs
    except ImportError:
        return
    try:
        GcsClient(address=address)
    except ray.exceptions.AuthenticationError as exc:
        if os.environ.get("RAY_AUTH_MODE", "").strip().lower() == "token":
            hint = (
                "it holds another token than this process's (RAY_AUTH_TOKEN, else the file RAY_AUTH_TOKEN_PATH "
                "names, else ~/.ray/auth_token)"
            )
        else:
            hint = (
                "it uses token authentication and this process sent no token: set RAY_AUTH_MODE=token (the token "
                "from RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token), or use --address auto on a node "
                "of the cluster"
            )
        said = str(exc).split(". ")[0]  # Ray's first sentence; the rest is its advice on ray.init
        raise RayUnavailable(f"cannot join the Ray cluster at {_named(address, source)}: {hint} ({said})") from None
    except Exception:  # noqa: BLE001 - anything else is ray.init's to report, as before
        return


def join_target(address: str, source: str = "address") -> str:
    """The ``host:port`` that joining ``address`` reaches: ``auto`` is the cluster a `ray start` on this machine
    recorded (Ray's file; else any GCS running here, as Ray itself falls back), refused at once when there is none;
    anything else is itself."""
    if address != "auto":
        return address
    from ray._private.services import get_ray_address_from_environment

    try:
        found = get_ray_address_from_environment("auto", None)
    except ConnectionError:
        raise RayUnavailable(
            f"{_named(address, source)}: no Ray is running on this machine (start one with `ray start --head`, "
            "or give the cluster's address)"
        ) from None
    try:
        check_reachable(str(found), source)
    except RayUnavailable:
        # Ray's record of the last `ray start` here outlives that Ray: name the record, not just the address.
        raise RayUnavailable(
            f"{_named(address, source)}: nothing answers at {found}, the cluster Ray last recorded on this machine "
            "(ray_current_cluster in Ray's temporary folder, left by a Ray that has stopped): start one with "
            "`ray start --head`, or give the cluster's address"
        ) from None
    return str(found)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IP address, IPv4-mapped IPv6 included) is on the loopback interface."""
    try:
        ip = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        return host == "localhost"
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


def private_token_file() -> Path | None:
    """The default token file ``~/.ray/auth_token``, readable by its owner only: made here when missing (Ray's
    format, 32 random bytes in hex, mode 0600), narrowed to 0600 when group or others may read it. None, touching
    nothing, where ``RAY_AUTH_TOKEN`` or ``RAY_AUTH_TOKEN_PATH`` gives the token instead."""
    if os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH"):
        return None
    path = Path.home() / ".ray" / "auth_token"
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        mode = path.stat().st_mode & 0o777
        if mode & 0o077:
            path.chmod(0o600)
            logger.warning("%s was readable beyond its owner (mode %o): narrowed to 0600", path, mode)
        return path
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32))
    return path


@contextmanager
def _loopback_only() -> Iterator[None]:
    """Within: Ray keeps a loopback node address instead of replacing it by the routable one (module docstring).
    Only this process's flag, only for the call that starts the local Ray; joining a cluster is left alone."""
    from ray._private import ray_constants

    saved = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    if saved is None:  # a Ray without the flag: nothing to clear; the warning after ray.init tells
        yield
        return
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved


def _reason(exc: BaseException) -> str:
    """``exc``'s message, with the authentication refusal Ray wraps in a bare ``ConnectionError``."""
    import ray

    cause = exc.__cause__
    if isinstance(cause, ray.exceptions.AuthenticationError) and cause is not exc:
        return f"{exc}: {cause}"
    return str(exc)


def _endpoint(address: str) -> tuple[str, str]:
    """(IP address, port) of a ``host:port``, the host resolved when it can be (``localhost:6379`` and
    ``127.0.0.1:6379`` are one endpoint)."""
    host, _, port = address.rpartition(":")
    try:
        return socket.gethostbyname(host.strip("[]")), port
    except OSError:
        return host, port


def _check_same_cluster(ray: Any, address: str | None) -> None:
    """Refuse an explicit ``host:port`` other than the GCS of the Ray this process has already joined: Ray cannot
    join a second cluster, and quietly running on the first would put the work where it was not asked to go.
    ``auto`` and ``ray://`` addresses name no GCS to compare with and are taken to mean the joined one."""
    if not address or address == "auto" or "://" in address:
        return
    current = ray.get_runtime_context().gcs_address
    if current and _endpoint(address) != _endpoint(current):
        raise RayUnavailable(
            f"this process has already joined the Ray cluster at {current}; it cannot also join {address!r}"
        )


# The GCS address of the Ray this process started with factory.core.numerics' pins in its environment: its workers
# inherit them, so its tasks need no runtime environment of their own (which cost a job about 8 %: no prestarted
# worker serves a task that has one, and every recycled worker is set up anew).
_pinned_gcs: str | None = None


def workers_inherit_pins(ray: Any) -> bool:
    """Whether the Ray this process is connected to is one :func:`connect_ray` started here, whose workers run with
    :data:`factory.core.numerics.PORTABLE_ENV` from their start; a joined cluster's do not (their raylets have their own
    environment), nor those of a Ray someone else started in this process."""
    return _pinned_gcs is not None and ray.is_initialized() and ray.get_runtime_context().gcs_address == _pinned_gcs


def connect_ray(address: str | None, num_cpus: int | None):
    """(the ray module, whether this call started or joined Ray: the caller shuts it down). Reuses a Ray this
    process already joined (an explicit host:port of another cluster is refused); joins the cluster at
    ``address``, or else at ``RAY_ADDRESS`` (checked reachable first; :func:`resolve_address`); else starts a new
    in-process Ray with ``num_cpus`` (None: all), never one a `ray start` left registered, serving only the
    loopback interface, token authentication on.
    Raises :class:`RayUnavailable`."""
    import ray

    if ray.is_initialized():
        _check_same_cluster(ray, address)
        return ray, False
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    address, source = resolve_address(address)
    if address:
        target = join_target(address, source)
        check_reachable(target, source)
        if target == address and "://" not in address:  # `auto` sends a token whenever one is found: Ray's rule
            check_authenticates(address, source)
        # A loopback-only head (see the module docstring) is joined on loopback, not at the address Ray would
        # put in its place, where nothing listens.
        host = target.removeprefix("ray://").rpartition(":")[0]
        try:
            with _loopback_only() if is_loopback(host) else nullcontext():
                ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError, ray.exceptions.AuthenticationError) as exc:
            raise RayUnavailable(f"cannot join the Ray cluster at {_named(address, source)}: {_reason(exc)}") from None
        stopping.keep_after()
        return ray, True
    global _pinned_gcs
    try:
        private_token_file()
        # The raylet, and so every worker it starts, inherits the pins; this process gets its own settings back.
        with numerics.environment(), _loopback_only():
            ray.init(
                address="local",
                num_cpus=num_cpus,
                include_dashboard=False,
                dashboard_host=LOOPBACK,
                _node_ip_address=LOOPBACK,
                **kwargs,
            )
    except (ConnectionError, RuntimeError, ValueError, OSError, ray.exceptions.AuthenticationError) as exc:
        raise RayUnavailable(f"cannot start a local Ray: {_reason(exc)}") from None
    stopping.keep_after()  # SIGTERM stops cleanly, as Ctrl-C, not by ray.init's sys.exit
    _pinned_gcs = ray.get_runtime_context().gcs_address
    node_ip = ray.util.get_node_ip_address()
    if not is_loopback(node_ip):
        logger.warning(
            "the local Ray took the node address %s instead of %s: its servers listen on every interface "
            "(token authentication still applies)",
            node_ip,
            LOOPBACK,
        )
    return ray, True
