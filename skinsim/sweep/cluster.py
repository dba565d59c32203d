"""Where a sweep runs: a ``dask.distributed`` client on a new LocalCluster or joined to a running
scheduler. Dask is an optional extra (``pip install "skinsim[dask]"``), imported only here, when a
client is started.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

from ..params import UsageError

__all__ = ["start_client", "client_session", "DASK_HINT"]

DASK_HINT = 'skinsim sweep needs dask.distributed, which is not installed: pip install "skinsim[dask]"'


def start_client(scheduler: str | None = None, workers: int | None = None):
    """A ``dask.distributed.Client``: connected to ``scheduler``, or on a new LocalCluster of
    ``workers`` single-threaded worker processes (default: the CPU count). Returns
    ``(client, cluster)``; ``cluster`` is None when joining a scheduler. Raises
    :class:`UsageError` when dask.distributed is not installed."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UsageError(DASK_HINT) from None
    if scheduler:
        return Client(scheduler), None
    n = int(workers or os.cpu_count() or 1)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


@contextmanager
def client_session(client=None, scheduler: str | None = None, workers: int | None = None):
    """The ``client`` given, left open; or one from :func:`start_client`, closed (with its
    LocalCluster) on the way out."""
    if client is not None:
        yield client
        return
    client, cluster = start_client(scheduler, workers)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
