"""The fault-injection checks (cli/reliability/checks.py), each run over real Zenoh sessions on
loopback: a check passes only if its fault demonstrably happened and its criterion held."""

from __future__ import annotations

import pytest

from coopsense.cli.reliability import checks as reliability
from coopsense.cli.reliability.check import Check


def passes(check: Check) -> None:
    detail = f"{check.name}: {check.measured}"
    assert check.happened, f"the fault was not seen: {detail}"
    assert check.held, f"the criterion did not hold: {detail}"


@pytest.mark.slow
def test_killing_a_fifth_leaves_the_survivors_connected_and_their_maps_within_125() -> None:
    passes(reliability.kill_a_fifth())


@pytest.mark.slow
def test_a_restarted_sensor_restores_its_map_and_rejoins_the_consensus() -> None:
    passes(reliability.kill_and_restart())


@pytest.mark.slow
def test_30_percent_loss_gives_no_nan_no_divergence_and_bounded_disagreement() -> None:
    passes(reliability.loss_30())


@pytest.mark.slow
def test_50_percent_loss_gives_no_nan_no_divergence_and_bounded_disagreement() -> None:
    passes(reliability.loss_50())


@pytest.mark.slow
def test_bursty_loss_gives_no_nan_no_divergence_and_bounded_disagreement() -> None:
    passes(reliability.bursty_loss())


@pytest.mark.slow
def test_latency_of_50_ms_gives_no_nan_no_divergence_and_bounded_disagreement() -> None:
    passes(reliability.latency())  # at 4 ticks/s: phases of 37 ms


@pytest.mark.slow
def test_each_half_of_a_partition_agrees_and_all_agree_after_the_heal() -> None:
    passes(reliability.partition_and_heal())


@pytest.mark.slow
def test_a_paused_sensor_is_declared_dead_and_rejoins_without_stale_state() -> None:
    passes(reliability.pause())


@pytest.mark.slow
def test_a_sensor_process_killed_by_sigkill_is_started_again_and_its_sensors_rejoin() -> None:
    passes(reliability.sigkill_a_worker())


@pytest.mark.slow
def test_a_sensor_process_frozen_past_its_lease_is_declared_gone_and_rejoins_after() -> None:
    passes(reliability.sigstop_a_worker())


@pytest.mark.slow
def test_the_world_killed_by_sigkill_ends_the_mission_naming_it_and_leaves_no_process() -> None:
    passes(reliability.world_killed())


@pytest.mark.slow
def test_ten_thousand_bad_frames_are_all_rejected_and_change_no_map() -> None:
    passes(reliability.bad_traffic())


@pytest.mark.slow
def test_strangers_cannot_connect_and_a_batch_cannot_forge_or_overhear_others() -> None:
    passes(reliability.strangers())


def test_a_check_whose_fault_never_happened_does_not_pass() -> None:
    check = Check("x", "nothing", "anything", held=True)
    assert not check.passed
    assert "fault not seen" in reliability.report([check])


def test_the_report_names_every_check_in_the_table() -> None:
    checks = [Check(name, "i", "c", {"m": 1}, happened=True, held=True) for name in "ab"]
    text = reliability.report(checks)
    assert text.count("| pass |") == 2
    assert "| a | i | c | m: 1 | pass |" in text
    assert "a \\| b" in reliability.report([Check("a | b", "i", "c")])  # escaped, one cell


def run_of(name: str, *, passed: bool, value: int) -> Check:
    return Check(name, "fault", "criterion", {"value": value}, happened=True, held=passed)


def test_runs_of_a_check_pass_as_one_row_only_if_every_run_passed() -> None:
    runs = [run_of("a", passed=True, value=1), run_of("a", passed=True, value=2)]
    row = reliability.combined(runs)
    assert row.passed
    assert row.measured == {"runs passed": "2 of 2", "value": 2}  # the last run's figures
    assert row.injected == "fault; 2 runs"
    runs.insert(1, run_of("a", passed=False, value=3))
    row = reliability.combined(runs)
    assert not row.passed
    assert row.measured == {"runs passed": "2 of 3", "value": 3}  # the failed run's figures


def test_a_run_whose_fault_was_not_seen_makes_the_row_unseen() -> None:
    unseen = Check("a", "fault", "criterion", {"value": 1}, happened=False, held=True)
    row = reliability.combined([run_of("a", passed=True, value=1), unseen])
    assert not row.happened
    assert "fault not seen" in reliability.report([row])


def test_rewriting_some_rows_keeps_the_others_in_place() -> None:
    old = reliability.report([run_of(n, passed=True, value=1) for n in ("a", "b", "nemesis, 9 s")])
    new = reliability.merged(
        old, [run_of("b", passed=False, value=2), run_of("c", passed=True, value=3)]
    )
    rows = [line for line in new.splitlines() if line.startswith("| ")][1:]
    assert [r.split(" | ")[0] for r in rows] == ["| a", "| b", "| c", "| nemesis, 9 s"]
    assert rows[0] == old.splitlines()[-3]  # a: untouched
    assert rows[1].endswith("| value: 2 | FAIL |")
    assert reliability.merged("", [run_of("a", passed=True, value=1)]) == reliability.report(
        [run_of("a", passed=True, value=1)]
    )
