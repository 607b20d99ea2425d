"""The training benchmark's phase clock: each phase's own time, nested phases taken out, so the
phases of a step add up to its wall time and no second is counted twice."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_train", REPO / "benchmarks/bench_train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Ticks:
    """A perf_counter that advances only when the code under test says so."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def spend(self, seconds: float) -> None:
        self.now += seconds


def test_nested_phases_are_counted_once_each(bench, monkeypatch):
    ticks = Ticks()
    monkeypatch.setattr(bench.time, "perf_counter", ticks)
    clock = bench.PhaseClock()
    inner = clock.wrap("critic forward", lambda: ticks.spend(2.0))

    def penalty():
        ticks.spend(1.0)
        inner()
        ticks.spend(0.5)
        return "gp"

    outer = clock.wrap("gradient penalty", penalty)
    assert outer() == "gp"  # the wrapped function's result passes through
    inner()
    assert dict(clock.seconds) == {"gradient penalty": 1.5, "critic forward": 4.0}
    assert sum(clock.seconds.values()) == ticks.now  # every second once


def test_a_phase_named_by_the_enclosing_one(bench, monkeypatch):
    """The backward inside a critic update is the critic's, the one outside the generator's."""
    ticks = Ticks()
    monkeypatch.setattr(bench.time, "perf_counter", ticks)
    clock = bench.PhaseClock()
    backward = clock.wrap(lambda outer: "critic backward" if outer == "critic update"
                          else "generator backward", lambda: ticks.spend(3.0))
    clock.wrap("critic update", backward)()
    backward()
    assert clock.seconds["critic backward"] == clock.seconds["generator backward"] == 3.0
    assert clock.seconds["critic update"] == 0.0


def test_the_phase_table_gives_shares_of_the_step(bench):
    phases = [{"variant": "new autoencoder", "steps": 4, "step_ms": 50.0,
               "phases_ms": {"generator forward": 15.0, "generator backward": 25.0,
                             "rest": 10.0}}]
    lines = bench.phase_table(phases)
    rows = {line.split(" | ")[0].lstrip("| "): line for line in lines if line.startswith("| ")}
    assert "| 15.0 | 30 % |" in rows["generator forward"]
    assert "| 25.0 | 50 % |" in rows["generator backward"]
    assert "– | –" in rows["critic forward"]  # not a phase of the autoencoder's step
    assert set(rows) >= {name for name, _ in bench.PHASES}
    assert bench.phase_table([]) == []
