"""The sim's stepping schedule (sim_bridge.stepping) driven by hand-written events, no bus:
the decisions of docs/architecture.md "Time, ticks and determinism" and "Restarts"."""

from __future__ import annotations

from shared.run_params import PipelineParams, RunParams
from sim_bridge.stepping import HOLD, WAIT, Decision, StepSchedule, gone_service


def schedule(lockstep: bool = True, goal_lag: int = 1) -> StepSchedule:
    # tick 0.1 s, free-run at twice wall speed, holds of 5 s, lockstep timeout 0.5 s
    return StepSchedule(0.1, 2.0, 5.0, ("mapping", "navigator"), lockstep, 0.5, goal_lag)


def started(s: StepSchedule, now: float = 100.0, tick: int = 0) -> StepSchedule:
    s.begin(now, tick, resumed=False)
    s.published(now, running=True)  # the first frame
    return s


def test_strict_lockstep_steps_on_the_command_and_the_decision_of_its_own_tick():
    s = started(schedule(goal_lag=0))
    assert s.next(100.01, 0) == WAIT
    s.command(0, 0.3, 0.1, sim_tick=0)
    assert s.next(100.02, 0) == WAIT  # the decision of tick 0 is not in
    s.goal(0, "goal", sim_tick=0)
    assert s.next(100.03, 0) == Decision("step", 0.3, 0.1, False)
    assert s.cmd is None and s.goal_states == {} and s.degraded_ticks == 0
    s.published(100.04, running=True)
    assert s.next(100.05, 1) == WAIT  # tick 1 waits for its own command again


def test_pipelined_lockstep_takes_the_decision_of_the_tick_before():
    s = started(schedule(goal_lag=1))
    s.command(0, 0.2, -0.4, sim_tick=0)
    # Tick 0 waits for the decision of tick -1: none is due before the episode.
    assert s.next(100.01, 0) == Decision("step", 0.2, -0.4, False)
    s.published(100.02, running=True)
    s.goal(1, "goal", sim_tick=1)  # tick 1's own decision comes before the command
    s.command(1, 0.5, 0.0, sim_tick=1)
    assert s.next(100.03, 1) == WAIT  # stepping past tick 1 needs the decision of tick 0
    s.goal(0, "goal", sim_tick=1)
    assert s.goal_states == {0: "goal", 1: "goal"}
    assert s.next(100.04, 1) == Decision("step", 0.5, 0.0, False)
    assert s.goal_states == {1: "goal"}  # what tick 2 waits for is kept
    s.goal(0, "done", sim_tick=2)  # older than any step still to come: dropped
    s.goal(4, "done", sim_tick=2)  # later than the sim: dropped
    assert s.goal_states == {1: "goal"}


def test_a_missing_command_times_out_into_a_degraded_zero_command():
    s = started(schedule(goal_lag=0))
    s.goal(0, "goal", sim_tick=0)
    assert s.next(100.5, 0) == WAIT  # 0.5 s is the timeout, not past it
    assert s.next(100.51, 0) == Decision("step", 0.0, 0.0, True)
    assert s.degraded_ticks == 1
    # A command that came, with the decision missing, is applied at the timeout, degraded.
    s.published(100.6, running=True)
    s.command(1, 0.3, 0.1, sim_tick=1)
    assert s.next(101.11, 1) == Decision("step", 0.3, 0.1, True)
    assert s.degraded_ticks == 2


def test_commands_of_another_tick_are_stale_in_lockstep():
    s = started(schedule())
    s.command(3, 0.3, 0.1, sim_tick=4)
    assert (s.stale_cmds, s.cmd, s.latest_cmd) == (1, None, (0.3, 0.1))


def test_a_done_decision_ends_the_episode_at_the_tick_that_waits_for_it():
    s = schedule(goal_lag=1)
    # A sim resumed at tick 5, with the decision of tick 4 recorded and 2 degraded ticks.
    s.reset(True, 0.5, 1, goal_states={4: "done"}, degraded_ticks=2)
    s.begin(50.0, 5, resumed=True)
    assert s.degraded_ticks == 3  # the resumed tick itself
    s.published(50.0, running=True)
    assert s.next(50.1, 5) == WAIT  # the command of tick 5 ends it, not the decision alone
    s.command(5, 0.3, 0.0, sim_tick=5)
    assert s.next(50.2, 5) == Decision("end", reason="done")


def test_a_hold_steps_nothing_until_released():
    s = started(schedule(goal_lag=0))
    s.token_gone("navigator", 100.2)
    s.token_gone("recorder", 100.2)  # not one the lockstep holds for
    assert s.away == {"navigator": 100.2} and s.holds == 1
    s.command(0, 0.3, 0.1, sim_tick=0)
    s.goal(0, "goal", sim_tick=0)
    assert s.next(105.0, 0) == HOLD  # a command and decision are in, and still nothing steps
    assert s.release(["navigator", "mapping"], 105.1) == {"navigator": 100.2}
    assert s.away == {} and s.published_wall == 105.1
    assert s.next(105.2, 0) == Decision("step", 0.3, 0.1, False)


def test_a_hold_is_given_up_after_rejoin_wait_and_the_timeout_counts_anew():
    s = started(schedule(goal_lag=0))
    s.token_gone("mapping", 200.0)
    assert s.next(205.0, 0) == HOLD  # 5 s is the wait, not past it
    assert s.next(205.01, 0) == Decision("wait", given_up=(("mapping", 200.0),))
    assert s.away == {}
    assert s.next(205.51, 0) == WAIT
    assert s.next(205.52, 0) == Decision("step", 0.0, 0.0, True)


def test_free_run_steps_when_due_with_the_latest_command():
    s = schedule(lockstep=False)
    s.begin(10.0, 0, resumed=False)
    assert s.due(0) == 10.0 and s.due(1) == 10.05
    assert s.next(10.0, 0) == Decision("step", 0.0, 0.0, True)  # no command yet
    s.command(0, 0.3, 0.1, sim_tick=1)  # a late command is the latest, not stale
    assert s.stale_cmds == 0
    assert s.next(10.04, 1) == WAIT
    assert s.next(10.05, 1) == Decision("step", 0.3, 0.1, False)
    s.goal(7, "done", sim_tick=2)  # any tick's decision: the latest
    assert s.next(10.1, 2) == Decision("end", reason="done")
    s.token_gone("navigator", 10.2)  # free-run holds for nobody
    assert s.away == {} and s.holds == 0


def test_free_run_resumed_at_a_later_tick_is_due_from_the_wall_time_it_starts():
    s = schedule(lockstep=False)
    s.begin(10.0, 40, resumed=False)  # 40 ticks of 0.1 s at twice wall speed: 2 s before
    assert s.run_wall_start == 8.0 and s.due(40) == 10.0 and s.due(41) == 10.05


def test_tick_periods_count_from_the_first_frame():
    s = schedule()
    assert s.tick_wall_ms() is None
    started(s, now=100.0)
    s.published(100.1, running=True)
    s.published(100.4, running=True)
    assert s.tick_wall_ms() == {"count": 2, "mean": 200.0, "p50": 200.0, "p95": 290.0}
    s.reset(True, 0.5, 1)
    assert s.tick_wall_ms() is None and s.published_wall == 0.0


def test_a_liveliness_sample_names_the_service_gone():
    assert gone_service("doorway/tb3/mapping/alive", "SampleKind.DELETE") == "mapping"
    assert gone_service("doorway/tb3/mapping/alive", "SampleKind.PUT") is None  # (back) alive
    assert gone_service("doorway/tb3/alive", "SampleKind.DELETE") is None  # another form


def test_the_run_section_gives_the_schedule_and_how_often_the_loop_looks():
    rp = RunParams(realtime_factor=3.0, rejoin_wait_s=7.0, hold_for=("anchors",), lockstep=False,
                   lockstep_timeout_s=0.25, pipeline=PipelineParams(goal_to_sim_ticks=0))
    s = StepSchedule.for_run(rp, 0.05)
    assert (s.tick_s, s.realtime_factor, s.rejoin_wait_s, s.hold_for, s.lockstep, s.timeout_s,
            s.goal_lag) == (0.05, 3.0, 7.0, ("anchors",), False, 0.25, 0)
    assert s.look_s == 0.001  # free-run steps on the wall clock
    s.reset(True, 0.5, 1)
    assert s.look_s == 0.01
