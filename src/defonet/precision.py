"""Which network precision is faster on this machine: measured once, then remembered.

Native bf16 units are necessary for bf16 to pay, not sufficient: on a Zen 4 CPU (AVX512-BF16,
no AMX) the bridge checkpoint's prediction took 15.9 ms in bf16 against 14.4 ms in fp32, while
an AMX Xeon runs it several times faster in bf16. So `--precision auto`:

- without native bf16 units (AVX2: bf16 is emulated, 268 ms against 13.6 ms fp32 for the slim
  model) picks fp32 without measuring;
- with them, times the loaded network in fp32 and in bf16 (`probe`: a fixed, small number of
  alternating calls with a deadline) and keeps bf16 only when it is clearly faster (fp32 is
  exact); a probe the deadline cut short decides for this process and is not remembered;
- remembers the choice in the user's cache folder, keyed on the CPU model and its kernel set,
  the torch version, the number of threads and the network's architecture (not its weights:
  they do not change the time), so the probe runs once per machine and network.

The cache is `$DEFONET_CACHE_DIR`, else `$XDG_CACHE_HOME/defonet`, else `~/.cache/defonet`: one
small JSON file per key (`precision-<digest>.json`). A file that cannot be read or parsed, or
holds another key or no valid choice, is measured again and rewritten; a cache folder that
cannot be written costs one warning line and a probe per process, never a failed prediction.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from defonet import hardware

PRECISIONS = ("auto", "fp32", "bf16")
#: the two a probe times, in this order
MEASURED = ("fp32", "bf16")
#: timed rounds (one call of each precision per round), after one untimed warm-up call of
#: each (oneDNN builds its kernels and reorders the weights on the first): the best of a few
#: is what an uncontended robot loop sees
PROBE_CALLS = 5
#: seconds for the whole probe, warm-ups included: no round starts after it (one always runs)
PROBE_DEADLINE_S = 2.0
#: bf16 must be this much faster to be chosen: fp32 is exact, and a few % is timing noise
BF16_MIN_GAIN = 0.05

CACHE_ENV = "DEFONET_CACHE_DIR"
BUSY_SOURCE = "measured on a busy machine, not cached"
CACHE_VERSION = 1


@dataclass(frozen=True)
class Probe:
    """One measurement: the best call time (ms) and the number of timed calls per precision.
    `settled`: every round ran; a probe the deadline cut short (a loaded machine) decides for
    this process only and is not cached."""

    choice: str
    best_ms: dict[str, float]
    calls: dict[str, int]
    settled: bool = True

    def to_dict(self) -> dict:
        return {"choice": self.choice, "best_ms": self.best_ms, "calls": self.calls,
                "settled": self.settled}


def probe(run: Callable[[str], object], calls: int = PROBE_CALLS,
          deadline_s: float = PROBE_DEADLINE_S,
          clock: Callable[[], float] = time.perf_counter) -> Probe:
    """Time `run(precision)` for fp32 and bf16 in alternating rounds.

    One untimed warm-up call of each, then rounds of one timed call of each, the order flipped
    every round (fp32 first, then bf16 first, ...), so both see the same moments of a shared
    machine and neither always runs right after the other. Rounds stop after `calls`, or when
    `deadline_s` (counted from the first warm-up) has passed at the end of one. Bounded by
    construction: at most 2 × (1 + calls) calls, and after the deadline no round starts, though
    one timed round always runs.
    """
    if calls < 1 or not deadline_s > 0:
        raise ValueError(f"probe needs calls >= 1 and a positive deadline, got {calls}, "
                         f"{deadline_s}")
    until = clock() + deadline_s
    for precision in MEASURED:
        run(precision)  # warm-up, untimed
    times: dict[str, list[float]] = {precision: [] for precision in MEASURED}
    for round_index in range(calls):
        order = MEASURED if round_index % 2 == 0 else MEASURED[::-1]
        for precision in order:
            began = clock()
            run(precision)
            times[precision].append(clock() - began)
        if clock() >= until:
            break
    best_ms = {precision: 1e3 * min(values) for precision, values in times.items()}
    counts = {precision: len(values) for precision, values in times.items()}
    faster = best_ms["bf16"] < (1.0 - BF16_MIN_GAIN) * best_ms["fp32"]
    return Probe("bf16" if faster else "fp32", best_ms, counts,
                 settled=min(counts.values()) == calls)


def cache_dir() -> Path:
    """Where choices are kept: $DEFONET_CACHE_DIR, else the XDG cache folder's defonet/."""
    explicit = os.environ.get(CACHE_ENV)
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME")
    # the XDG spec: a relative XDG_CACHE_HOME is invalid and must be ignored
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "defonet"


def cache_key(architecture: Mapping) -> dict:
    """What the faster precision depends on. JSON-normalised, so it compares equal to a read."""
    import torch

    key = {"version": CACHE_VERSION, "cpu_model": hardware.cpu_model(),
           "cpu_capability": hardware.cpu_capability(), "torch": torch.__version__,
           "threads": torch.get_num_threads(), "architecture": architecture}
    return json.loads(json.dumps(key, sort_keys=True))


def cache_path(key: Mapping) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]
    return cache_dir() / f"precision-{digest}.json"


def read_cached(key: Mapping) -> str | None:
    """The cached choice for `key`, or None (missing, unreadable, corrupt or another key's)."""
    try:
        data = json.loads(cache_path(key).read_text(encoding="utf-8"))
    except (OSError, ValueError):  # ValueError: bad JSON or bad UTF-8
        return None
    if not isinstance(data, dict) or data.get("key") != key or data.get("choice") not in MEASURED:
        return None
    return str(data["choice"])


def write_cached(key: Mapping, result: Probe) -> Path | None:
    """Remember a probe's choice; a folder that cannot be written is one warning line."""
    from defonet.outputs import write_text_atomic

    path = cache_path(key)
    text = json.dumps({"key": key, **result.to_dict()}, indent=1, sort_keys=True) + "\n"
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        print(f"defonet: warning: cannot keep the measured precision in {path} "
              f"({exc.strerror or exc}); it is measured again next time", file=sys.stderr)
        return None
    return path


@dataclass(frozen=True)
class Choice:
    """The precision to run, and why: given, no native bf16, measured now, or cached."""

    precision: str
    source: str
    probe: Probe | None = None


def choose(requested: str, architecture: Mapping | None,
           run: Callable[[str], object]) -> Choice:
    """Resolve `requested` (auto, fp32, bf16) for a network of `architecture` (None: a model
    without a torch generator, which runs in fp32 whatever is asked). `run(precision)` is one
    call of the network, for the probe."""
    from defonet.errors import UserError

    if requested not in PRECISIONS:
        raise UserError(f"precision must be one of {list(PRECISIONS)}, got {requested!r}")
    if requested != "auto":
        if requested == "bf16" and not hardware.native_bf16():
            print("defonet: warning: bf16 on a CPU without native bf16 (no AMX, no AVX512-BF16) "
                  "is emulated, ~20x slower than fp32 (268 vs 13.6 ms measured on an AVX2 "
                  "CPU); --precision auto picks fp32 here", file=sys.stderr)
        return Choice(requested, "given")
    if architecture is None:
        return Choice("fp32", "no torch network")
    if not hardware.native_bf16():
        return Choice("fp32", "no native bf16")
    key = cache_key(architecture)
    cached = read_cached(key)
    if cached is not None:
        return Choice(cached, "cached")
    result = probe(run)
    if result.settled:
        write_cached(key, result)
    # a probe its deadline cut short (a loaded machine) is this process's choice only
    return Choice(result.choice, "measured" if result.settled else BUSY_SOURCE, result)
