"""Joining Ray: the one this process already joined, a cluster at an address, or a new local Ray on loopback."""

from __future__ import annotations

import socket
from typing import Any

CONNECT_TIMEOUT_S = 10.0  # to reach a cluster's address before Ray is asked to join it


class RayUnavailable(RuntimeError):
    """Ray could not be started or reached; the message names the address."""


def check_reachable(address: str) -> None:
    """Refuse at once a ``host:port`` or ``ray://host:port`` where nothing listens: ``ray.init`` would retry for
    about a quarter of an hour. ``auto`` (and any other form) is left to Ray, which fails quickly."""
    target = address.removeprefix("ray://")
    if (target == address and "://" in address) or ":" not in target:
        return
    host, _, port = target.rpartition(":")
    if not port.isdigit() or not host:
        raise RayUnavailable(f"{address!r} is not a Ray address: expected auto, ray://host:10001 or host:port")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise RayUnavailable(
            f"cannot join the Ray cluster at {address!r}: nothing answers at {host}:{port} ({exc.strerror or exc})"
        ) from None


def connect_ray(address: str | None, num_cpus: int | None):
    """(the ray module, whether this call started Ray). Reuses a Ray this process already joined; with ``address``
    joins that cluster (checked reachable first); else starts a new in-process Ray with ``num_cpus`` (None: all),
    never one a `ray start` left registered, serving only the loopback interface. Raises :class:`RayUnavailable`."""
    import ray

    if ray.is_initialized():
        return ray, False
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    if address:
        check_reachable(address)
        try:
            ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise RayUnavailable(f"cannot join the Ray cluster at {address!r}: {exc}") from None
        return ray, True
    try:
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            dashboard_host="127.0.0.1",
            _node_ip_address="127.0.0.1",
            **kwargs,
        )
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise RayUnavailable(f"cannot start a local Ray: {exc}") from None
    return ray, True
