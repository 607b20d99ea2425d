"""Scenario tables assembled from synthetic per-sample predictions with known errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from defonet.evaluation import scenarios
from evaluation_support import scored_row

PITCH_M = 0.02


def row(method, predicted_m, fem_m, **fields):
    return scored_row(method, predicted_m, fem_m, PITCH_M, **fields)


def fem_deflection_m(material, payload_kg, position_m):
    """A made-up FEM truth: plywood sags more, payload more, mid-span (0.3 m) the most."""
    stiffness = {"plywood": 1.0, "aluminium": 0.15}[material]
    weight = 1.0 + payload_kg / 6.3
    return 0.011 * stiffness * weight * math.sin(math.pi * position_m / 0.6)


def bridge_rows(rng, draws=5):
    """`draws` draws per Table-I cell, the load jittered within ±1 cm of its mark as the
    simulator draws them; the GAN errs by random amounts, the still baseline by all."""
    rows, errors = [], {}
    for material in ("plywood", "aluminium"):
        for payload in (0.0, 5.0):
            for position in (0.1, 0.2, 0.3):
                cell_errors = rng.normal(0, 0.003, size=draws)
                errors[(material, payload, position)] = cell_errors
                for draw, error in enumerate(cell_errors):
                    at_m = position + rng.uniform(-0.01, 0.01)
                    fem = fem_deflection_m(material, payload, at_m)
                    fields = {"material": material, "payload_kg": payload, "load_position_m": at_m,
                              "case_position_m": position, "case_draw": draw,
                              "robot_case": True}
                    rows.append(row("gan", fem + error, fem, **fields))
                    rows.append(row("no_deformation", 0.0, fem, **fields))
    # a random-load test sample that happens to stand at a paper case is not one of its draws
    rows.append(row("gan", 1.0, 0.01, material="plywood", payload_kg=0.0,
                    load_position_m=0.1, robot_case=False))
    return rows, errors


def test_table_i_rmse_over_five_draws_a_cell_and_the_paper_numbers(rng):
    rows, errors = bridge_rows(rng)
    table = scenarios.bridge_table(rows)
    assert len(table["cells"]) == 12
    for (material, payload, position), cell_errors in errors.items():
        cell = table["cells"][f"{material}_payload{payload:g}kg_at{round(position * 100)}cm"]
        assert cell["n"] == 5
        # the RMSE of the hand-made errors, not their mean or the last one
        expected_cm = 100 * np.sqrt(np.mean(cell_errors**2))
        assert cell["rmse_cm"]["gan"] == pytest.approx(expected_cm)
        truths = [r["fem_max_m"] for r in rows if r["method"] == "no_deformation"
                  and r["material"] == material and r["payload_kg"] == payload
                  and r["case_position_m"] == position]
        assert cell["rmse_cm"]["no_deformation"] == pytest.approx(
            100 * np.sqrt(np.mean(np.square(truths))), rel=1e-9)
        assert cell["paper_rmse_cm"] == scenarios.PAPER_TABLE_I_CM[(material, payload)][position]
        assert cell["agreement"]["gan"]["n"] == 5
    assert table["cells"]["plywood_payload5kg_at30cm"]["paper_rmse_cm"] == 9.0
    assert all(v["draws"] == 5 and v["n"] == 15 for v in table["verdicts"].values())


def test_a_case_is_right_only_when_every_draw_is_judged_as_the_fem_judges_it():
    rows = []
    # plywood, 5 kg at 30 cm sags past the 1.5 cm clearance; draw 3 of the GAN calls it safe
    for draw in range(5):
        for position in (0.1, 0.2, 0.3):
            fem = 0.02 * math.sin(math.pi * position / 0.6)
            predicted = 0.014 * math.sin(math.pi * position / 0.6) if draw == 3 else fem
            rows.append(row("gan", predicted, fem, material="plywood", payload_kg=5.0,
                            load_position_m=position, case_position_m=position,
                            case_draw=draw, robot_case=True))
    table = scenarios.bridge_table(rows, clearance_m=0.015)
    verdict = table["verdicts"]["plywood_payload5kg"]
    assert verdict["agreement"]["gan"] == {"agree": 4, "n": 5}
    assert verdict["correct"]["gan"] is False and verdict["fem_safe"] is False
    assert table["cells"]["plywood_payload5kg_at30cm"]["agreement"]["gan"] == {"agree": 4, "n": 5}
    assert table["cells"]["plywood_payload5kg_at10cm"]["agreement"]["gan"] == {"agree": 5, "n": 5}
    assert table["verdicts_correct"]["gan"] == {"correct": 0, "cases": 1}


def test_safety_verdict_per_case_against_the_fem():
    rows = []
    for material, payload, fem, predicted in [("plywood", 0.0, 0.012, 0.013),
                                              ("plywood", 5.0, 0.019, 0.012),  # missed
                                              ("aluminium", 0.0, 0.002, 0.003),
                                              ("aluminium", 5.0, 0.003, 0.004)]:
        for position in (0.1, 0.2, 0.3):
            scale = math.sin(math.pi * position / 0.6)
            rows.append(row("gan", predicted * scale, fem * scale, material=material,
                            payload_kg=payload, load_position_m=position))
    table = scenarios.bridge_table(rows, clearance_m=0.015)
    verdicts = table["verdicts"]
    assert verdicts["plywood_payload5kg"]["fem_safe"] is False
    assert verdicts["plywood_payload5kg"]["paper_safe"] is False
    assert verdicts["plywood_payload5kg"]["predicted_safe"]["gan"] is True
    assert verdicts["plywood_payload5kg"]["correct"]["gan"] is False
    assert verdicts["plywood_payload0kg"]["fem_worst_m"] == pytest.approx(0.012)
    assert all(verdicts[k]["correct"]["gan"] for k in verdicts if k != "plywood_payload5kg")
    assert table["verdicts_correct"]["gan"] == {"correct": 3, "cases": 4}


def test_samples_off_the_paper_grid_are_left_out_of_table_i():
    rows = [row("gan", 0.01, 0.01, material="plywood", payload_kg=0.0, load_position_m=0.25),
            row("gan", 0.01, 0.01, material="steel", payload_kg=0.0, load_position_m=0.1),
            row("gan", 0.01, 0.01, material="plywood", payload_kg=2.5, load_position_m=0.1)]
    table = scenarios.bridge_table(rows)
    assert all(cell["n"] == 0 for cell in table["cells"].values())


def test_rows_of_a_dataset_that_marks_no_robot_case_are_placed_by_their_load_position():
    """Scoring gives every row `robot_case` (False where the dataset marks none): then a row
    at a paper case is that case's sample."""
    rows = [row("gan", 0.011, 0.010, material="plywood", payload_kg=0.0, load_position_m=0.1,
                robot_case=False)]
    cell = scenarios.bridge_table(rows)["cells"]["plywood_payload0kg_at10cm"]
    assert cell["n"] == 1 and cell["rmse_cm"]["gan"] == pytest.approx(0.1)


def test_foam_sink_verdicts_and_route_follow_the_clearance():
    rows = []
    sinks = {("castor", 0.0): 0.008, ("side", 0.0): 0.005,
             ("castor", 5.0): 0.021, ("side", 5.0): 0.012}
    for (wheel, payload), sink in sinks.items():
        for draw, error in enumerate((-0.001, 0.001, -0.001, 0.001, 0.0)):
            fields = {"scene": "foam", "wheel": wheel, "payload_kg": payload,
                      "case_draw": draw, "robot_case": True}
            # draw 4 of the loaded side wheel: the GAN sinks it past the clearance
            predicted = 0.016 if (wheel, payload, draw) == ("side", 5.0, 4) else sink + error
            rows.append(row("gan", predicted, sink, **fields))
            rows.append(row("no_deformation", 0.0, sink, **fields))
    table = scenarios.foam_table(rows, clearance_m=0.015)
    castor_loaded = table["cells"]["castor_payload5kg"]
    assert castor_loaded["n"] == 5
    assert castor_loaded["fem_sink_m"] == pytest.approx(0.021)
    assert castor_loaded["rmse_cm"]["gan"] == pytest.approx(100 * np.sqrt(4 * 0.001**2 / 5))
    assert castor_loaded["agreement"]["gan"] == {"agree": 5, "n": 5}
    assert table["cells"]["side_payload5kg"]["agreement"]["gan"] == {"agree": 4, "n": 5}
    # the loaded route is the FEM's in every draw (the castor decides it); unloaded too
    assert table["routes"]["payload5kg"]["agreement"]["gan"] == {"agree": 5, "n": 5}
    assert table["routes"]["payload0kg"]["agreement"]["no_deformation"] == {"agree": 5, "n": 5}
    assert castor_loaded["fem_obstacle"] and castor_loaded["predicted_obstacle"]["gan"]
    assert not table["cells"]["side_payload5kg"]["fem_obstacle"]
    assert table["routes"]["payload5kg"]["fem"] == "hard_floor"
    assert table["routes"]["payload5kg"]["gan"] == "hard_floor"
    assert table["routes"]["payload0kg"]["gan"] == "foam"
    # Predicting no sink at all sends the loaded robot over the foam: the wrong route.
    assert table["routes"]["payload5kg"]["no_deformation"] == "foam"
    assert table["routes"]["payload5kg"]["paper"] == "hard_floor"


def test_generalisation_error_per_unseen_length_in_voxels_and_cm():
    rows = []
    errors = {0.9: [0.004, -0.002], 1.2: [0.01, 0.006]}
    for length, length_errors in errors.items():
        for payload, error in zip((0.0, 5.0), length_errors):
            fem = 0.01 * length * (1 + payload / 6.3)
            rows.append(row("gan", fem + error, fem, length_m=length, payload_kg=payload,
                            load_position_m=length / 2))
    table = scenarios.generalisation_table(rows)
    for length, length_errors in errors.items():
        entry = table[f"length{round(length * 100)}cm"]
        mean_abs = float(np.mean(np.abs(length_errors)))
        assert entry["error_cm"]["gan"] == pytest.approx(100 * mean_abs)
        assert entry["error_vox"]["gan"] == pytest.approx(mean_abs / PITCH_M)
        assert entry["by_payload"]["payload5kg"]["error_cm"]["gan"] == pytest.approx(
            100 * abs(length_errors[1]))
    assert table["length90cm"]["paper_error_vox"] == 1.0
    assert table["length120cm"]["paper_error_cm"] == 4.4


def test_scenario_dispatch():
    assert set(scenarios.scenario_tables("bridge", [])) == {"table_i"}
    assert set(scenarios.scenario_tables("foam", [])) == {"foam"}
    assert set(scenarios.scenario_tables("generalisation", [])) == {"generalisation"}
    assert scenarios.is_safe(0.0149) and not scenarios.is_safe(0.015)


def test_paper_scenario_from_config_or_simulated_scene():
    # a configured paper scenario wins; another name falls back to what the samples are
    assert scenarios.paper_scenario("generalisation", {"bridge"}) == "generalisation"
    assert scenarios.paper_scenario("my_planks", {"bridge"}) == "bridge"
    assert scenarios.paper_scenario("my_foam", {"foam"}) == "foam"
    # imported COMSOL data is no paper scenario: no bridge table of empty cells
    assert scenarios.paper_scenario("physnet", {"physnet"}) is None
    assert scenarios.paper_scenario("mixed", {"bridge", "foam"}) is None
    assert scenarios.scenario_tables(None, []) == {}
