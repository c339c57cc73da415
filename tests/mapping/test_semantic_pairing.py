"""Which occupancy a tick's observations meet (services.mapping.semantic_pairing), driven by
hand-written ticks; the occupancies are stand-ins, the pairing never reads them."""

from __future__ import annotations

from services.mapping.semantic_pairing import EARLY, LATE, READY, STALE, SemanticPairing

HORIZON = 3  # ticks


def test_observations_after_later_scans_meet_their_own_ticks_occupancy():
    p = SemanticPairing()
    for tick in (0, 1, 2):  # camera ticks 0 and 2; the observations lag two ticks
        if tick % 2 == 0:
            p.keep(tick, f"occ{tick}")
        assert p.occupancy_out(tick, HORIZON) is None
    assert p.take(0, "obs0", occupancy_tick=2, cycles=True) == (READY, "occ0")
    assert p.take(1, "obs1", occupancy_tick=2, cycles=False) == (READY, None)
    assert p.take(2, "obs2", occupancy_tick=2, cycles=True) == (READY, "occ2")
    assert p.probability == {} and p.last_tick == 2 and (p.late, p.stale) == (0, 0)


def test_observations_before_their_scan_wait_for_it():
    p = SemanticPairing()
    assert p.take(0, "obs0", occupancy_tick=None, cycles=True) == (EARLY, None)
    assert p.take(1, "obs1", occupancy_tick=None, cycles=False) == (EARLY, None)
    p.keep(0, "occ0")
    assert p.occupancy_out(0, HORIZON) == "obs0"  # taken now, against tick 0's occupancy
    assert p.take(0, "obs0", occupancy_tick=0, cycles=True) == (READY, "occ0")
    assert p.early == {1: "obs1"}


def test_a_repeat_is_stale_and_a_tick_whose_scan_never_went_in_is_late():
    p = SemanticPairing()
    p.keep(0, "occ0")
    p.occupancy_out(0, HORIZON)
    assert p.take(0, "obs0", occupancy_tick=0, cycles=True) == (READY, "occ0")
    assert p.take(0, "obs0", occupancy_tick=0, cycles=True) == (STALE, None)
    # Tick 2's observations come early; its scan never goes in, tick 3's does.
    assert p.take(2, "obs2", occupancy_tick=0, cycles=True) == (EARLY, None)
    assert p.occupancy_out(3, HORIZON) is None
    assert p.early == {} and (p.late, p.stale) == (1, 1)


def test_an_occupancy_past_the_horizon_is_dropped_and_its_observations_are_late():
    p = SemanticPairing()
    p.keep(2, "occ2")
    p.occupancy_out(2, HORIZON)
    p.keep(4, "occ4")
    p.occupancy_out(5, HORIZON)  # 2 >= 5 - 3: kept
    assert set(p.probability) == {2, 4}
    p.occupancy_out(6, HORIZON)  # 2 < 6 - 3: gone
    assert set(p.probability) == {4}
    assert p.take(2, "obs2", occupancy_tick=6, cycles=True) == (LATE, None)
    assert p.late == 1 and p.last_tick == 2
    p.reset()
    assert (p.probability, p.early, p.last_tick, p.late, p.stale) == ({}, {}, -1, 0, 0)
