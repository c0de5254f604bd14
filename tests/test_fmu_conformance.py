"""Conformance suite of DamagedCompositePlate.fmu: issue 9's table, row by row, and a
randomised host.

Issue 9 measured thirteen ways in which a real co-simulation host got silently wrong
results or a dead process. :data:`ROWS` maps each row to the tests that replay it exactly
as the host did (they live beside the code they exercise); ``test_every_row_is_replayed``
checks that each named test exists, so the index cannot rot, and ``pytest -m conformance``
runs them all (``conftest.py`` marks them). The randomised host (``tests/random_host.py``)
then drives the built FMU with random legal and illegal call sequences, step sizes and
input values, each batch in its own capped subprocess, against an oracle made of the
library's Simulator and the FMI 2.0 state machine, and this module asserts 0 crashes,
0 hangs and 0 findings (a status that differs from the oracle's, an output that differs bit
for bit, or a refusal without a message).
"""

from __future__ import annotations

import ast
import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent

#: issue 9's table: row -> (what the host did, the tests that replay it, "file::test")
ROWS: dict[int, tuple[str, tuple[str, ...]]] = {
    1: ("a step fails inside Simulator.advance", (
        "test_simulator_steps.py::test_a_failure_mid_step_leaves_the_state_bit_identical",
        "test_fmu_state_machine.py::test_a_step_that_raises_leaves_the_whole_state_bit_identical",
        "test_fmu_state_machine.py::"
        "test_a_failure_inside_the_simulator_mid_step_leaves_the_state_bit_identical",
    )),
    2: ("max_substep = 1e-9", (
        "test_simulator_steps.py::test_max_substep_has_a_floor",
    )),
    3: ("one 10 s / 20 s communication step", (
        "test_simulator_steps.py::test_long_steps_are_bounded_in_memory_and_agree",
    )),
    4: ("a coarser communication step", (
        "test_simulator_steps.py::test_results_do_not_depend_on_the_communication_step",
    )),
    5: ("fmi2ExitInitializationMode again in step mode", (
        "test_fmu_state_machine.py::test_second_exit_initialization_is_refused_not_a_reset",
    )),
    6: ("currentCommunicationPoint off the FMU's time, doStep after terminate, "
        "setupExperiment after init", (
        "test_fmu_state_machine.py::test_a_communication_point_that_is_not_the_fmus_time_is_refused",
        "test_fmu_state_machine.py::test_do_step_after_terminate_is_discarded",
        "test_fmu_state_machine.py::test_setup_experiment_after_initialisation_is_refused",
        "test_fmu_state_machine.py::test_restoring_a_state_restores_its_time",
    )),
    7: ("q_inf = 1e30 Pa", (
        "test_fmu_plate.py::test_q_far_beyond_flutter_fails_naming_q_inf_and_q_flutter",
        "test_fmu_plate.py::test_bad_input_gives_discard_with_message",
    )),
    8: ("gust inputs of 1e30", (
        "test_fmu_plate.py::test_every_input_declares_its_range_and_the_zero_order_hold",
        "test_fmu_plate.py::test_bad_input_gives_discard_with_message",
    )),
    9: ("logging off", (
        "test_fmu_plate.py::test_errors_reach_the_host_with_logging_off",
    )),
    10: ("fmpy.ssp and Ecos on the SSP", (
        "test_fmu_cosim.py::test_fmpy_ssp_runs_the_bound_system_without_being_given_the_bindings",
        "test_fmu_ecos.py::test_ecos_runs_the_ssp_as_libcosim_does",
    )),
    11: ("the README's C-host command copied as written", (
        "test_readme_routes.py::test_the_readme_c_host_command_runs_as_written",
    )),
    12: ("a multi-threaded BLAS host, the gust FMU run first", (
        "test_fmu_plate.py::test_outputs_do_not_depend_on_the_hosts_blas_threads",
    )),
    13: ("time_scale >> 1 against aerodamage evolve", (
        "test_simulator_steps.py::test_scaled_lives_agree_with_evolve",
    )),
}

#: randomised host: batches (one subprocess each) x sequences per batch
BATCHES = 4
SEQUENCES = 8
#: caps of one batch's subprocess
MEMORY_CAP = 3 * 1024**3
TIMEOUT_S = 300


def replaying_tests() -> set[str]:
    """Every "file::test" named in ROWS."""
    return {t for _, tests in ROWS.values() for t in tests}


def _defined_tests(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {n.name for n in tree.body
            if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}


def test_every_row_is_replayed() -> None:
    assert sorted(ROWS) == list(range(1, 14))
    missing = []
    for node in sorted(replaying_tests()):
        file, name = node.split("::")
        path = TESTS / file
        if not path.is_file() or name not in _defined_tests(path):
            missing.append(node)
    assert not missing, f"tests named in ROWS that do not exist: {missing}"


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


@pytest.mark.slow
@pytest.mark.parametrize("batch", range(BATCHES))
def test_random_host(plate_fmu: Path, tmp_path: Path, batch: int) -> None:
    """Random legal and illegal call sequences: no crash, no hang, no finding."""
    out = tmp_path / "findings.json"
    seed = 1000 * (batch + 1)
    try:
        res = subprocess.run(
            [sys.executable, str(TESTS / "random_host.py"), str(plate_fmu), str(seed),
             str(SEQUENCES), str(out)],
            capture_output=True, text=True, timeout=TIMEOUT_S, preexec_fn=_cap, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the random host hung (seeds {seed}..{seed + SEQUENCES - 1}, "
                    f"{TIMEOUT_S} s)")
    assert res.returncode == 0, (f"the random host crashed (exit {res.returncode}):\n"
                                 f"{res.stdout[-2000:]}\n{res.stderr[-4000:]}")
    results = json.loads(out.read_text(encoding="utf-8"))
    assert len(results) == SEQUENCES
    findings = [(r["seed"], f) for r in results for f in r["findings"]]
    assert not findings, "\n".join(f"seed {s}: {f}" for s, f in findings)
    # not vacuous: the sequences stepped, compared outputs and made illegal calls
    total = {k: sum(r[k] for r in results) for k in ("ok_steps", "compared", "illegal",
                                                      "refused_steps", "restored")}
    assert total["ok_steps"] >= 10 * SEQUENCES and total["compared"] >= total["ok_steps"]
    assert total["illegal"] >= 1 and total["refused_steps"] >= 1 and total["restored"] >= 1
