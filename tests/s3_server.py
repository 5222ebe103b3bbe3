"""A real S3-compatible server for the object-storage tests: moto in server mode on loopback.

:func:`s3_server` (session fixture) starts ``moto.server.ThreadedMotoServer`` on 127.0.0.1 and a free port; every
S3 client of the process (and of the Ray workers it starts) is pointed at it through the environment, as a
deployment would be:
``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY`` (moto accepts any), ``AWS_DEFAULT_REGION`` and
``AWS_ENDPOINT_URL`` (botocore ≥ 1.31 reads it, so s3fs, boto3 and zarr's FsspecStore all see it without any
``storage_options``). :func:`s3_bucket` makes a new, empty bucket for one test.

Import the fixtures into a test module (``from s3_server import s3_bucket, s3_server``); moto is in the dev
extra, and the importing module is skipped where it or s3fs is not installed.
"""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator

import pytest

moto_server = pytest.importorskip("moto.server", reason="moto[server] is not installed (dev extra)")
pytest.importorskip("s3fs", reason="s3fs is not installed (objectstore extra)")

CREDENTIALS = {
    "AWS_ACCESS_KEY_ID": "factory-test",
    "AWS_SECRET_ACCESS_KEY": "factory-test-secret",
    "AWS_DEFAULT_REGION": "us-east-1",
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# Set when this module is imported, at collection, so that it is in the environment before the session's Ray
# starts: Ray's workers (which run the job's tasks) inherit the environment Ray was started with, as a cluster's
# nodes would have theirs. The server itself starts with the first test that asks for it.
ENDPOINT = f"http://127.0.0.1:{_free_port()}"
os.environ.update({**CREDENTIALS, "AWS_ENDPOINT_URL": ENDPOINT})


@pytest.fixture(scope="session")
def s3_server() -> Iterator[str]:
    """The endpoint URL of the moto S3 server of the session (the environment already points S3 clients at it)."""
    port = int(ENDPOINT.rsplit(":", 1)[1])
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    try:
        yield ENDPOINT
    finally:
        server.stop()


@pytest.fixture
def s3_bucket(s3_server: str) -> str:
    """A new, empty bucket on the session's server; its name (without ``s3://``)."""
    import s3fs

    name = f"factory-{uuid.uuid4().hex[:12]}"
    s3fs.S3FileSystem(skip_instance_cache=True).mkdir(name)
    return name
