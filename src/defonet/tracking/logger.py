"""Lightning's MLflow logger, reporting a tracking server it cannot reach in one line.

Its own module, imported only when a training starts: Lightning is slow to import, and
`defonet.tracking` must import without it (`predict` needs no training stack). At module level,
so a logger pickles (a `ddp_spawn` trainer travels to its workers that way).
"""

from __future__ import annotations

from lightning.pytorch.loggers import MLFlowLogger

from defonet.tracking.remote import ReachableClient, reported_unreachable


class ReachableMLFlowLogger(MLFlowLogger):
    """`MLFlowLogger` whose client, and the run it makes on first use, raise
    `TrackingUnreachable` when the server does not answer (Lightning logs through it)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._reachable_uri = str(kwargs["tracking_uri"])

    @property
    def experiment(self):
        with reported_unreachable(self._reachable_uri):
            client = super().experiment
        return ReachableClient(client, self._reachable_uri)
