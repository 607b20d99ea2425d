"""An MLflow tracking server over HTTP: how long it may stay silent, and one line when it does.

MLflow's REST client retries a refused connection, a timeout or a 429/5xx answer with urllib3's
exponential backoff: no wait before the first retry, then factor × 2, × 4, × 8 … seconds (at most
120 s each, plus up to 1 s of jitter). Its own defaults (7 retries, factor 2, 120 s per try) keep
a command waiting about 4 minutes per request on a server that is down, and up to 20 on one that
swallows packets. The logger config (conf/logger/mlflow.yaml) bounds that; the values go to MLflow
as its environment variables, which it reads at every request, so they hold for every client of
the process, Lightning's logger included.

Metrics are logged synchronously: a log call waits through the retries, so a brief outage only
pauses the training, and a longer one ends it with one line naming the server
(`TrackingUnreachable`), never with metrics silently dropped.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass

from defonet.errors import ConfigError, UserError

#: logger config key → the MLflow environment variable it sets
HTTP_ENV = {
    "http_max_retries": "MLFLOW_HTTP_REQUEST_MAX_RETRIES",
    "http_backoff_factor_s": "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR",
    "http_timeout_s": "MLFLOW_HTTP_REQUEST_TIMEOUT",
}
#: urllib3 never waits longer than this between two tries (`Retry.DEFAULT_BACKOFF_MAX`).
BACKOFF_CAP_S = 120


class TrackingUnreachable(UserError):
    """The tracking server did not answer, retries included."""


@dataclass(frozen=True)
class HttpSettings:
    max_retries: int
    backoff_factor_s: int
    timeout_s: int

    @classmethod
    def from_logger(cls, logger_cfg) -> HttpSettings:
        """The `logger.http_*` keys, checked (one `ConfigError` line naming the key)."""
        missing = [key for key in HTTP_ENV if key not in logger_cfg]
        if missing:  # a logger config written before these keys existed
            raise ConfigError(f"logger.{missing[0]} is missing from the logger config (conf/"
                              f"logger/*.yaml set {', '.join(HTTP_ENV)})")
        values = {key: _whole_number(key, logger_cfg.get(key)) for key in HTTP_ENV}
        settings = cls(values["http_max_retries"], values["http_backoff_factor_s"],
                       values["http_timeout_s"])
        retry_limit, backoff_limit = _mlflow_limits()
        _require_range("http_max_retries", settings.max_retries, 0, retry_limit)
        _require_range("http_backoff_factor_s", settings.backoff_factor_s, 0, backoff_limit)
        _require_range("http_timeout_s", settings.timeout_s, 1, None)
        return settings

    def apply(self) -> None:
        """For every MLflow request of this process from now on (call before the first)."""
        values = (self.max_retries, self.backoff_factor_s, self.timeout_s)
        for variable, value in zip(HTTP_ENV.values(), values):
            os.environ[variable] = str(value)
        logging.getLogger("urllib3.connectionpool").addFilter(_NO_RETRY_NOTICES)


def backoff_window_s(max_retries: int, backoff_factor_s: float) -> float:
    """How long the waits between the tries of one request add up to (jitter left out)."""
    return float(sum(min(BACKOFF_CAP_S, backoff_factor_s * 2 ** (n - 1))
                     for n in range(2, max_retries + 1)))


def _whole_number(key: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"logger.{key}={value!r} is not a whole number "
                          "(MLflow reads it as an integer)")
    return value


def _require_range(key: str, value: int, low: int, high: int | None) -> None:
    if value < low or (high is not None and value > high):
        bound = f"between {low} and {high}" if high is not None else f">= {low}"
        raise ConfigError(f"logger.{key}={value} must be {bound}")


def _mlflow_limits() -> tuple[int | None, int | None]:
    """MLflow's own caps on retries and backoff factor (it refuses a request beyond them).
    Internal names of MLflow: a version without them leaves the range open here."""
    import mlflow.environment_variables as variables

    limits = (getattr(variables, "_MLFLOW_HTTP_REQUEST_MAX_RETRIES_LIMIT", None),
              getattr(variables, "_MLFLOW_HTTP_REQUEST_MAX_BACKOFF_FACTOR_LIMIT", None))
    return tuple(None if limit is None else int(limit.get()) for limit in limits)


class _NoRetryNotices(logging.Filter):
    """urllib3 logs every retry as a warning: several lines of stderr per outage. What a user
    needs is the outcome: the request goes through, or one line says the server is gone."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Retrying")


_NO_RETRY_NOTICES = _NoRetryNotices()
_ERRNO = re.compile(r"\[Errno -?\d+\] ([^'\")\]]+)")


def _chain(exc: BaseException) -> Iterator[BaseException]:
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = exc.__cause__ or exc.__context__


def unreachable_reason(exc: BaseException) -> str | None:
    """Why the server could not be reached ("Connection refused", "timed out"), when that is
    what `exc` comes from; None for every other failure (a refused value, a missing run)."""
    import requests

    for link in _chain(exc):
        if isinstance(link, requests.exceptions.Timeout):
            return "timed out"
        if isinstance(link, requests.exceptions.ConnectionError):
            found = _ERRNO.search(str(link))
            return found.group(1).strip() if found else "connection failed"
    return None


def unreachable_error(tracking_uri: str, reason: str) -> TrackingUnreachable:
    from mlflow.environment_variables import (
        MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR,
        MLFLOW_HTTP_REQUEST_MAX_RETRIES,
        MLFLOW_HTTP_REQUEST_TIMEOUT,
    )

    from defonet.tracking import redact_credentials

    # What MLflow really used: the config's values once applied, else its own defaults.
    retries = MLFLOW_HTTP_REQUEST_MAX_RETRIES.get()
    window_s = backoff_window_s(retries, MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR.get())
    return TrackingUnreachable(
        f"logger.tracking_uri={redact_credentials(tracking_uri)}: the MLflow tracking server "
        f"does not answer ({reason}; {retries} retries over {window_s:.0f} s, "
        f"{MLFLOW_HTTP_REQUEST_TIMEOUT.get()} s per try); start it, or give it longer with "
        "logger.http_max_retries / logger.http_timeout_s")


@contextlib.contextmanager
def reported_unreachable(tracking_uri: str) -> Iterator[None]:
    """Inside: a server that cannot be reached raises `TrackingUnreachable`, one line."""
    try:
        yield
    except TrackingUnreachable:
        raise
    except Exception as exc:
        reason = unreachable_reason(exc)
        if reason is None:
            raise
        raise unreachable_error(tracking_uri, reason) from None


class ReachableClient:
    """An `MlflowClient` whose every call reports an unreachable server in one line."""

    def __init__(self, client, tracking_uri: str):
        self._client = client
        self._tracking_uri = tracking_uri

    def __getattr__(self, name: str):
        if name.startswith("__") or name in ("_client", "_tracking_uri"):
            raise AttributeError(name)  # copy and pickle probe these before __init__ ran
        attr = getattr(self._client, name)
        if not callable(attr):
            return attr

        @functools.wraps(attr)
        def call(*args, **kwargs):
            with reported_unreachable(self._tracking_uri):
                return attr(*args, **kwargs)

        return call
