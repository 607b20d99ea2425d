"""Shared helpers for the evaluation tests (no tests here)."""

from __future__ import annotations


def scored_row(method, predicted_m, fem_m, pitch_m, **fields):
    """One scored test sample as `evaluation.scenarios` reads it."""
    base = {"method": method, "scene": "bridge", "material": None, "payload_kg": None,
            "load_position_m": None, "length_m": None, "wheel": None, "pitch_m": pitch_m,
            "predicted_max_m": predicted_m, "fem_max_m": fem_m}
    base.update(fields)
    return base
