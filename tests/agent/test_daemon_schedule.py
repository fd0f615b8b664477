"""What the reporter sends when (pure, on a fake clock): rhythm, back-off through an outage, commands."""

from __future__ import annotations

import random

import pytest

from pentaslice_agent.client import Backoff
from pentaslice_agent.reporting import ReportSchedule, commands_to_apply, report_interval_s
from pentaslice_contracts.farm import AgentCommand, PrintState, ReportReply


@pytest.mark.parametrize(
    ("lease_s", "interval_s"),
    [(60.0, 1.0), (4.0, 1.0), (2.0, 0.5), (1.0, 0.25), (0.01, 0.05)],
)
def test_interval_is_a_quarter_of_the_lease_and_at_most_a_second(lease_s: float, interval_s: float) -> None:
    assert report_interval_s(lease_s) == pytest.approx(interval_s)


def schedule(interval_s: float = 1.0, cap_s: float = 8.0) -> ReportSchedule:
    return ReportSchedule(interval_s, Backoff(base_s=0.5, cap_s=cap_s, rng=random.Random(7)))


def test_reports_keep_their_rhythm_and_go_out_at_once_while_the_api_answers() -> None:
    plan = schedule()
    sent_at = []
    now = 0.0
    while now < 5.0:
        if plan.report_due(now):
            plan.reported(now)
            assert plan.send_due(now, pending=True)
            plan.sent(now)
            sent_at.append(now)
        now += plan.wait_s(now, pending=False) or 0.001
    assert sent_at == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0])


def test_an_outage_backs_off_sending_but_not_reporting_and_recovery_sends_at_once() -> None:
    plan = schedule(interval_s=1.0, cap_s=8.0)
    reports = tries = 0
    delays = []
    now = 0.0
    while now < 60.0:  # the API is away for a minute
        if plan.report_due(now):
            plan.reported(now)
            reports += 1
        if plan.send_due(now, pending=True):
            tries += 1
            delays.append(plan.send_failed(now))
        now += max(plan.wait_s(now, pending=True), 1e-6)
    assert reports == 60, "a report every second, the API or not"
    assert all(0.0 < d <= 8.0 for d in delays)
    assert delays[-1] >= 4.0, "the delay grew to the cap's range"
    assert tries < 20, f"{tries} tries in a minute: not backing off"
    # The API is back: the next due try succeeds, and after that sending follows the reports again.
    now = plan.next_send_at
    assert plan.send_due(now, pending=True)
    plan.sent(now)
    assert plan.backoff.failures == 0
    assert plan.send_due(now + 0.01, pending=True)


def test_nothing_pending_means_no_send_and_waiting_until_the_next_report() -> None:
    plan = schedule(interval_s=0.5)
    plan.reported(10.0)
    assert not plan.send_due(10.0, pending=False)
    assert plan.wait_s(10.0, pending=False) == pytest.approx(0.5)
    plan.send_failed(10.0)
    assert plan.wait_s(10.0, pending=True) <= 0.5


def test_backoff_grows_with_jitter_up_to_its_cap_and_resets() -> None:
    backoff = Backoff(base_s=0.5, cap_s=10.0, rng=random.Random(1))
    delays = [backoff.next_delay_s() for _ in range(12)]
    ceilings = [min(10.0, 0.5 * 2**n) for n in range(12)]
    for delay, ceiling in zip(delays, ceilings, strict=True):
        assert ceiling / 2 <= delay <= ceiling
    assert len({round(d, 6) for d in delays[6:]}) > 1, "capped delays still vary (jitter)"
    backoff.reset()
    assert 0.25 <= backoff.next_delay_s() <= 0.5


def test_backoff_of_agents_that_failed_together_spreads_out() -> None:
    agents = [Backoff(base_s=1.0, cap_s=30.0, rng=random.Random(seed)) for seed in range(50)]
    for agent in agents:
        for _ in range(5):
            agent.next_delay_s()
    fifth = [agent.next_delay_s() for agent in agents]
    assert max(fifth) - min(fifth) > 5.0


def reply(state: PrintState = PrintState.PRINTING, commands: list[AgentCommand] | None = None) -> ReportReply:
    return ReportReply(state=state, lease_expires_at=None, accepted=1, last_seq=1, commands=commands or [])


def test_commands_are_applied_in_the_order_given() -> None:
    order = [AgentCommand.PAUSE, AgentCommand.RESUME, AgentCommand.CANCEL]
    assert commands_to_apply(reply(commands=order), canceling=False) == order
    assert commands_to_apply(reply(), canceling=False) == []


def test_a_print_the_api_shows_canceled_is_canceled_once() -> None:
    assert commands_to_apply(reply(PrintState.CANCELED), canceling=False) == [AgentCommand.CANCEL]
    assert commands_to_apply(reply(PrintState.CANCELED), canceling=True) == []
    stop = [AgentCommand.EMERGENCY_STOP]
    assert commands_to_apply(reply(PrintState.CANCELED, stop), canceling=False) == stop
