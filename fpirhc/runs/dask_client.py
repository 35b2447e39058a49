"""A dask.distributed client for the pool launcher's ``backend=dask`` (an external scheduler, or a LocalCluster)."""
from __future__ import annotations

import contextlib
from typing import Optional

__all__ = ["dask_client"]


@contextlib.contextmanager
def dask_client(address: Optional[str], n_jobs: int):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:  # prepare() checks this too, before anything starts
        raise RuntimeError("hydra.launcher.backend=dask needs dask.distributed: pip install 'fpirhc[dask]'") from e
    import logging

    quiet = logging.getLogger("distributed")  # its INFO chatter would come out in Hydra's [HYDRA] format
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    cluster = None
    try:
        if address:
            client = Client(address)
        else:
            cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    finally:
        quiet.setLevel(level)


