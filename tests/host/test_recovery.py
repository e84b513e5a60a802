"""The planner's recovery from a start inside the keep-out (host/recovery.py, docs/FAULTS.md "A
host restarted away from the plan"): its phases, from the pool's restart pose, with a vehicle
that is wherever the reference's node 0 was a cycle earlier."""

from __future__ import annotations

import numpy as np

from host import recovery
from host.angles import wrap_pi
from host.mission import load_mission, mission_reference

PERIOD_S = 0.01


def fly_ideally(reference, x, cycles: int):
    """(windows, states): each cycle's window, the vehicle then at the window's node 0."""
    windows, states = [], []
    for i in range(cycles):
        window = reference.update(i * PERIOD_S, x, None)
        windows.append(window)
        states.append(x.copy())
        x = x.copy()
        x[0:3], x[5] = window.positions_m[0], window.yaw_rad[0]
    return windows, np.array(states)


def test_a_start_in_the_free_box_needs_no_recovery_and_the_plan_starts_at_once():
    mission = load_mission("pool")
    reference = mission_reference(mission, 5, 0.1)
    box = reference.keepout.box
    assert not recovery.needed((0.0, 0.0, 0.5), box) and recovery.needed((4.17, -0.24, 0.5), box)
    x = np.zeros(12)
    x[0:3], x[5] = (0.0, 0.0, 0.5), 2.5      # facing far from the plan: from the free box no turn reaches a wall
    reference.update(0.0, x, None)
    assert reference.recovering is None and np.allclose(reference.start_m, x[0:3])


def test_from_inside_the_keepout_it_backs_off_holding_the_yaw_turns_in_the_box_then_plans_from_there():
    mission = load_mission("pool")
    reference = mission_reference(mission, 5, 0.1)
    box = reference.keepout.box
    x = np.zeros(12)
    x[0:3], x[5] = (4.17, -0.24, 0.27), 1.40 + 2 * np.pi    # any branch of the yaw
    windows, states = fly_ideally(reference, x, 400)
    assert reference.recovering is None                       # done within 4 s
    outside = np.max(np.maximum(np.maximum(box[0] - states[:, 0:3], states[:, 0:3] - box[1]), 0.0), axis=1)
    yaw_moved = np.abs(states[:, 5] - x[5]) > 1e-9
    first_turn = int(np.argmax(yaw_moved))
    assert first_turn > 0 and outside[first_turn:].max() <= 0.03 + 1e-9   # no turn before the box is reached
    assert np.all(np.diff(outside[:first_turn]) <= 1e-12)                 # the back-off only gets out
    speeds = np.linalg.norm(np.diff(states[:first_turn, 0:3], axis=0), axis=1) / PERIOD_S
    assert speeds.max() <= recovery.RecoverySettings().speed_mps + 1e-9
    rates = np.abs([wrap_pi(d) for d in np.diff(states[:, 5])]) / PERIOD_S   # the NMPC's branch (nmpc.py)
    assert rates.max() <= recovery.RecoverySettings().yaw_rate_radps + 1e-9
    end = recovery.safe_point(x[0:3], box)
    np.testing.assert_allclose(reference.start_m, end)       # the plan starts where the recovery ended
    plan_yaw = np.arctan2(*(mission.goal_m - end)[1::-1])
    assert abs(wrap_pi(windows[-1].yaw_rad[0] - plan_yaw)) < 1e-9
    assert abs(wrap_pi(states[-1, 5] - plan_yaw)) < 1e-9 and states[-1, 0] > end[0] + 0.2   # flying the plan


def test_flying_resumed_after_a_gap_recovers_only_from_inside_the_keepout():
    """No update for longer than CMD_TIMEOUT (the host stopped flying: a failsafe) is a start
    again; a shorter one (skipped cycles) is not, nor is a gap ending in the free box."""
    from host.reference import RESUME_GAP_S

    mission = load_mission("pool")
    inside, drifted = np.zeros(12), np.zeros(12)
    inside[0:3], drifted[0:3], drifted[5] = (0.0, 0.0, 0.5), (0.3, -0.2, 0.3), 1.4
    for gap_s, x, recovers in [(RESUME_GAP_S * 0.8, drifted, False), (2.0, inside, False), (2.0, drifted, True)]:
        reference = mission_reference(mission, 5, 0.1)
        fly_ideally(reference, inside, 10)
        window = reference.update(9 * PERIOD_S + gap_s, x, None)
        assert (reference.recovering is not None) == recovers, gap_s
        if recovers:   # the back-off's first node is where the vehicle is, at its yaw
            np.testing.assert_allclose(window.positions_m[0], x[0:3])
            assert np.all(window.yaw_rad == 1.4)
