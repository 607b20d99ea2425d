"""Where the FEM load paths run: local processes, or a Dask or Ray cluster.

Nothing here schedules work. joblib runs the load paths (`defonet.data.simulate`), and its own
backends hand them to a cluster: this module connects to one (or starts a local one when no
address is given), registers the backend and closes what it opened. Each load path sets its own
single BLAS thread, so a dataset simulated on cluster workers is byte-identical to a serial one
provided the workers run the same package versions on the same CPU type (docs/scaling.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from defonet.errors import ConfigError, UserError, one_line

#: engines whose joblib backend needs a cluster connection made here
CLUSTER_BACKENDS = ("dask", "ray")


@contextmanager
def fem_backend(backend: str | None, address: str | None, n_jobs: int,
                connect_timeout_s: float) -> Iterator[None]:
    """Run the joblib work inside this block on `backend` (null: local processes).

    `address` names a running cluster (`tcp://host:8786` for Dask, `ray://host:10001` or
    `auto` for Ray); null starts a local one of `n_jobs` worker processes for this run. A
    scheduler that does not answer within `connect_timeout_s` is one UserError."""
    if not backend:
        if address:
            raise ConfigError(f"cluster_address={address!r} is set but joblib_backend is null: "
                              f"name the cluster's engine ({' or '.join(CLUSTER_BACKENDS)})")
        yield
        return
    if int(n_jobs) == 1:
        raise ConfigError(f"joblib_backend={backend} with n_jobs=1 runs everything here, not on "
                          "the cluster: pass n_jobs=-1 (all its workers) or a worker count")
    from joblib import parallel_config

    connect = {"dask": _dask_cluster, "ray": _ray_cluster}.get(backend)
    if connect is None:
        _require_registered(backend)
        with parallel_config(backend=backend):
            yield
        return
    with connect(address, int(n_jobs), float(connect_timeout_s)), parallel_config(backend=backend):
        yield


def _require_registered(backend: str) -> None:
    from joblib.parallel import BACKENDS

    if backend not in BACKENDS:
        raise ConfigError(f"joblib_backend={backend!r} is not a joblib backend (known: "
                          f"{', '.join(sorted(set(BACKENDS) | set(CLUSTER_BACKENDS)))})")


def _missing_extra(engine: str) -> ConfigError:
    return ConfigError(f"joblib_backend={engine} needs {engine} installed: "
                       "pip install 'defonet[cluster]'")


@contextmanager
def _dask_cluster(address: str | None, n_jobs: int, timeout_s: float) -> Iterator[None]:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise _missing_extra("dask") from None
    if address is None:
        # processes, one thread each: the FEM holds the GIL in Python-level assembly
        workers = None if n_jobs < 0 else n_jobs
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster):
            yield
        return
    try:
        client = Client(address, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"cluster_address={address!r}: cannot reach the Dask scheduler "
                        f"({one_line(exc)[:200]})") from None
    try:
        yield
    finally:
        client.close()


@contextmanager
def _ray_cluster(address: str | None, n_jobs: int, timeout_s: float) -> Iterator[None]:
    try:
        import ray
        from ray.util.joblib import register_ray
    except ImportError:
        raise _missing_extra("ray") from None
    # Ray has no connect timeout of its own for ray.init; it retries up to its own limit.
    options = {"include_dashboard": False, "log_to_driver": False}
    if address is None and n_jobs > 0:
        options["num_cpus"] = n_jobs
    try:
        ray.init(address=address, **options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise UserError(f"cluster_address={address!r}: cannot reach the Ray cluster "
                        f"({one_line(exc)[:200]})") from None
    register_ray()
    try:
        yield
    finally:
        ray.shutdown()
