"""The navigator's goal outcome totals (services/navigator/goal_outcomes.py)."""

from services.navigator.goal_outcomes import GoalOutcomes


def test_a_terminal_status_is_counted_once_and_a_preempted_goal_from_the_finished_list():
    g = GoalOutcomes()
    g.take([], {"goal_id": "1", "state": "active"})
    g.take([], {"goal_id": "1", "state": "succeeded"})
    g.take([], {"goal_id": "1", "state": "succeeded"})  # the same end, repeated: not again
    assert g.totals() == {"succeeded_total": 1, "aborted_total": 0, "canceled_total": 0}
    g.take([], {"goal_id": "2", "state": "succeeded"})  # another goal in the same state
    g.take([{"goal_id": "3", "state": "canceled"}], {"goal_id": "4", "state": "active"})
    g.take([], {"goal_id": "4", "state": "aborted"})
    assert g.totals() == {"succeeded_total": 2, "aborted_total": 1, "canceled_total": 1}
    assert g.last_status == {"goal_id": "4", "state": "aborted"}


def test_resume_goes_on_from_the_recorded_totals_and_reset_forgets_them():
    g = GoalOutcomes()
    g.resume(3, 1, 2, "7", "aborted")
    g.take([], {"goal_id": "7", "state": "aborted"})  # the recorded end: counted already
    assert g.totals() == {"succeeded_total": 3, "aborted_total": 1, "canceled_total": 2}
    g.reset()
    assert g.totals() == {"succeeded_total": 0, "aborted_total": 0, "canceled_total": 0}
    assert g.last_status == {}
