"""cdpr_common.policy.InputPolicy without DDS: lockstep exact-stamp join and realtime
latest-with-age and pacing, driven by a fake clock (integer ns)."""

from __future__ import annotations

import pytest

from cdpr_common.policy import InputPolicy, Step

MS = 1_000_000  # ns


class FakeClock:
    """A clock the test moves by hand: now [ns]."""

    def __init__(self, now: int = 0) -> None:
        self.now = now

    def __call__(self) -> int:
        return self.now


def test_lockstep_joins_by_exact_stamp_in_stamp_order_whatever_the_arrival_order():
    policy = InputPolicy("lockstep", ("state", "bounds"))
    assert policy.offer("bounds", 20 * MS, "b20") == []
    assert policy.offer("state", 10 * MS, "s10") == []
    assert policy.offer("state", 20 * MS, "s20") == [
        Step(20 * MS, {"state": "s20", "bounds": "b20"}, {"state": 20 * MS, "bounds": 20 * MS})
    ]
    # 10 ms never completed and is now older than the last step: refused, counted by the node
    assert policy.offer("bounds", 10 * MS, "b10") == []
    assert [r.key for r in policy.take_refusals()] == ["stale_bounds"]
    assert policy.take_refusals() == []


def test_lockstep_rejected_input_still_completes_its_step_and_the_stamp_filter_applies():
    policy = InputPolicy("lockstep", ("state", "bounds"), stamps=lambda s: s % (20 * MS) == 0)
    assert policy.offer("state", 10 * MS, "s10") == []  # not a control tick: ignored, not refused
    assert policy.offer("state", 20 * MS, None) == []
    steps = policy.offer("bounds", 20 * MS, "b20")
    assert [(s.stamp, s.inputs) for s in steps] == [(20 * MS, {"state": None, "bounds": "b20"})]
    assert policy.take_refusals() == []


def test_realtime_uses_the_trigger_stamp_when_present_else_the_newest_and_flags_old_inputs():
    clock = FakeClock(100 * MS)
    policy = InputPolicy("realtime", ("wrench", "state", "bounds"), clock_ns=clock, max_age_ns=50 * MS)
    policy.offer("state", 80 * MS, "s80")
    policy.offer("state", 90 * MS, "s90")
    policy.offer("bounds", 90 * MS, "b90")
    assert policy.offer("bounds", 95 * MS, None) == []  # rejected: ignored
    (step,) = policy.offer("wrench", 80 * MS, "w80")
    assert step.inputs == {"wrench": "w80", "state": "s80", "bounds": "b90"}
    assert step.stamps == {"wrench": 80 * MS, "state": 80 * MS, "bounds": 90 * MS} and step.stale is None
    clock.now = 145 * MS  # the newest state (90 ms) is 55 ms old
    (step,) = policy.offer("wrench", 90 * MS, "w90")
    assert step.inputs["state"] == "s90" and step.stale is not None and "0.055 s" in step.stale
    assert policy.offer("wrench", 80 * MS, "again") == []  # not after the last (fresh) step
    assert [r.key for r in policy.take_refusals()] == ["stale_wrench"]
    (step,) = policy.offer("wrench", 90 * MS, "retry")  # a stale step does not advance the last step
    assert step.stale is not None


def test_realtime_waits_for_every_input_and_paces_by_the_minimum_interval():
    clock = FakeClock(0)
    policy = InputPolicy("realtime", ("state", "bounds"), clock_ns=clock, min_interval_ns=15 * MS)
    assert policy.offer("state", 0, "s0") == []  # no bounds yet: no step
    policy.offer("bounds", 0, "b0")
    ticks = []
    for k in range(1, 9):  # states every 10 ms: a tick every second state (>= 15 ms apart)
        clock.now = k * 10 * MS
        ticks += [s.stamp for s in policy.offer("state", k * 10 * MS, f"s{k}")]
    assert ticks == [10 * MS, 30 * MS, 50 * MS, 70 * MS]


def test_realtime_exact_pairs_in_either_order_and_skips_rejected_pairs():
    policy = InputPolicy("realtime", ("state", "cables"), exact=True)
    assert policy.offer("cables", 10 * MS, "c10") == []
    assert [s.inputs for s in policy.offer("state", 10 * MS, "s10")] == [{"state": "s10", "cables": "c10"}]
    assert policy.offer("state", 20 * MS, None) == [] and policy.offer("cables", 20 * MS, "c20") == []
    steps = policy.offer("state", 30 * MS, "s30") + policy.offer("cables", 30 * MS, "c30")
    assert [s.stamp for s in steps] == [30 * MS]


def test_bad_configuration_names_the_argument():
    with pytest.raises(ValueError, match="mode"):
        InputPolicy("fast", ("a",))
    with pytest.raises(ValueError, match="trigger"):
        InputPolicy("realtime", ("a", "b"), trigger="c")
    with pytest.raises(ValueError, match="clock_ns"):
        InputPolicy("realtime", ("a",), max_age_ns=1)


def test_realtime_refuses_a_trigger_without_inputs_or_lagging_behind_the_newest_input():
    clock = FakeClock(1000 * MS)
    policy = InputPolicy(
        "realtime", ("wrench", "state", "bounds"), clock_ns=clock, max_age_ns={"state": 50 * MS}, max_lag_ns=30 * MS
    )
    assert policy.offer("wrench", 900 * MS, "w") == []
    assert [r.key for r in policy.take_refusals()] == ["wrench_no_inputs"]
    policy.offer("state", 1000 * MS, "s")
    policy.offer("bounds", 1000 * MS, "b")
    assert policy.offer("wrench", 960 * MS, "old") == []  # 40 ms behind the newest state/bounds
    assert [r.key for r in policy.take_refusals()] == ["wrench_stale"]
    (step,) = policy.offer("wrench", 1000 * MS, "new")
    assert step.stale is None and step.inputs == {"wrench": "new", "state": "s", "bounds": "b"}
    clock.now = 1100 * MS  # newest state 100 ms old: the step is stale (the node refuses it)
    policy.offer("bounds", 1090 * MS, "b2")
    (step,) = policy.offer("wrench", 1090 * MS, "w2")
    assert step.stale is not None and step.stale.startswith("stale state")
    assert policy.newest_age_ns("state") == 100 * MS


def test_realtime_inputs_named_newest_always_take_their_newest_value():
    policy = InputPolicy("realtime", ("wrench", "state", "bounds"), newest=("bounds",))
    for stamp in (10 * MS, 20 * MS):
        policy.offer("state", stamp, f"s{stamp // MS}")
        policy.offer("bounds", stamp, f"b{stamp // MS}")
    (step,) = policy.offer("wrench", 10 * MS, "w10")
    assert step.inputs == {"wrench": "w10", "state": "s10", "bounds": "b20"}


def test_realtime_old_trigger_becomes_a_stale_step_when_asked():
    policy = InputPolicy("realtime", ("state", "bounds"), old_is_stale=True)
    policy.offer("bounds", 0, "b")
    assert policy.offer("state", 20 * MS, "s20")[0].stale is None
    (old,) = policy.offer("state", 10 * MS, "s10")
    assert old.stamp == 10 * MS and old.stale.startswith("old input") and policy.take_refusals() == []


# ---- the clock source (the plant): its own states are the `source` input ---------------------------
def plant_policy(mode: str, clock: FakeClock | None = None, max_age_ns: int | None = None) -> InputPolicy:
    """The plant's policy: lockstep waits on the control ticks (every 2nd 10 ms step); realtime
    answers must carry the stamp of a state published in the last max_age_ns."""
    return InputPolicy(
        mode,
        ("state", "tension_cmd"),
        source="state",
        clock_ns=clock,
        max_age_ns=None if max_age_ns is None else {"state": max_age_ns},
        stamps=lambda s: s % (20 * MS) == 0,
    )


def test_plant_lockstep_applies_the_command_of_the_step_it_waits_on_whatever_the_arrival_order():
    policy = plant_policy("lockstep")
    assert policy.offer("state", 0, "x0") == []  # waiting on step 0
    (step,) = policy.offer("tension_cmd", 0, "u0")
    assert step == Step(0, {"state": "x0", "tension_cmd": "u0"}, {"state": 0, "tension_cmd": 0})
    assert policy.offer("tension_cmd", 10 * MS, "u10") == []  # not a control tick: ignored, not refused
    assert policy.offer("tension_cmd", 40 * MS, "u40") == []  # early (the plant is not there yet): kept
    assert policy.offer("state", 20 * MS, "x20") == []
    (step,) = policy.offer("tension_cmd", 20 * MS, "u20")
    assert (step.stamp, step.inputs["tension_cmd"]) == (20 * MS, "u20")
    (step,) = policy.offer("state", 40 * MS, "x40")  # the early command completes its step at once
    assert (step.stamp, step.inputs["tension_cmd"]) == (40 * MS, "u40")
    assert policy.offer("tension_cmd", 20 * MS, "again") == []  # a step already applied: refused
    assert [r.key for r in policy.take_refusals()] == ["stale_tension_cmd"]


def test_plant_realtime_applies_only_answers_to_states_published_within_the_age():
    """Command freshness (issue 17): fake clock; states every 10 ms stamped with the clock."""
    clock = FakeClock(0)
    policy = plant_policy("realtime", clock, max_age_ns=250 * MS)
    for k in range(100):
        clock.now = k * 10 * MS
        assert policy.offer("state", clock.now, k) == []
    clock.now = 990 * MS
    (step,) = policy.offer("tension_cmd", 990 * MS, "u99")
    assert step.inputs == {"state": 99, "tension_cmd": "u99"} and step.stale is None
    assert len(policy.offer("tension_cmd", 800 * MS, "u80")) == 1  # 0.19 s old: fresh
    assert len(policy.offer("tension_cmd", 990 * MS, "again")) == 1  # a second answer to one state: fresh too
    assert policy.take_refusals() == []
    year_2100 = 4_102_444_800 * 10**9
    for stamp in (700 * MS, year_2100, 0, 990 * MS + 1):  # forgotten (0.29 s), invented, unstamped, off by 1 ns
        assert policy.offer("tension_cmd", stamp, "bad") == []
    refusals = policy.take_refusals()
    assert [r.key for r in refusals] == ["tension_cmd_stale"] * 4
    assert all("not the stamp of a state published in the last 0.25 s" in r.detail for r in refusals)
    clock.now = 990 * MS + 250 * MS + 1  # still remembered, too old by now
    assert policy.offer("tension_cmd", 990 * MS, "late") == []
    (refusal,) = policy.take_refusals()
    assert refusal.key == "tension_cmd_stale" and "0.250 s old" in refusal.detail
    assert policy.offer("tension_cmd", 995 * MS, None) == [] and policy.take_refusals() == []  # rejected: ignored
    assert len(policy.recent["state"]) <= 26  # states older than the age are forgotten
    off = plant_policy("realtime")  # freshness off: every stamp is an answer
    off.offer("state", 5, "x")
    assert [s.stamp for s in off.offer("tension_cmd", 0, "u") + off.offer("tension_cmd", 0, "u")] == [0, 0]


def test_the_time_of_an_input_is_its_stamp_in_lockstep_and_the_clock_in_realtime():
    lockstep = InputPolicy("lockstep", ("a",))
    assert lockstep.time_ns() == 0  # nothing yet: sim time 0
    assert lockstep.time_ns(30 * MS) == 30 * MS and lockstep.time_ns() == 30 * MS  # unstamped: newest so far
    assert lockstep.time_ns(10 * MS) == 10 * MS and lockstep.time_ns() == 30 * MS
    clock = FakeClock(123 * MS)
    realtime = InputPolicy("realtime", ("a",), clock_ns=clock)
    assert realtime.time_ns(5) == 123 * MS and realtime.time_ns() == 123 * MS
    with pytest.raises(ValueError, match="source"):
        InputPolicy("realtime", ("a", "b"), source="c")
