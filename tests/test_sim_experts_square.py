"""Square's scripted expert: the turn choices (pure functions) and one real placement."""

import os

import numpy as np
import pytest

from fgo_studio.errors import ConfigError
from fgo_studio.sim.experts import expert_class, expert_tasks, make_expert
from fgo_studio.sim.experts.base import wrap_angle
from fgo_studio.sim.experts.square import HANDLE_HEADINGS, WRIST_GAIN, WRIST_LIMIT, grasp_turn, pick_turn, place_turn

os.environ.setdefault("MUJOCO_GL", "egl")


def test_square_is_a_regular_expert_named_by_the_task_registry():
    assert "square" in expert_tasks()
    assert type(make_expert("square")) is expert_class("square")
    assert make_expert("square").grip == "auto"
    with pytest.raises(ConfigError, match=r"grip must be one of \['along', 'across', 'auto'\], got 'sideways'"):
        make_expert("square", grip="sideways")


@pytest.mark.parametrize("q7", [-1.5, 0.0, 0.8, 1.5])
def test_place_turn_squares_the_nut_and_never_points_the_handle_away_from_the_robot(q7):
    for nut_yaw_deg in range(-180, 180, 7):
        yaw = np.radians(nut_yaw_deg)
        t = place_turn(yaw, q7)
        heading = wrap_angle(yaw + t, 2 * np.pi)
        assert min(abs(wrap_angle(heading - h, 2 * np.pi)) for h in HANDLE_HEADINGS) < 1e-9
        assert abs(wrap_angle(heading, 2 * np.pi)) > np.radians(89)  # +x: 5.4 cm beyond the peg, out of reach
        assert abs(t) <= np.pi + 1e-9


def test_pick_turn_prefers_the_small_turn_unless_it_runs_the_wrist_onto_its_stop():
    assert pick_turn([0.3, -0.2], 0.0) == -0.2
    # from q7 = 0.8 a -80° turn ends near 0.8 + 1.4 * 1.40 = 2.75 > WRIST_LIMIT: take +100° instead
    t = pick_turn([np.radians(-80), np.radians(100)], 0.8)
    assert t == pytest.approx(np.radians(100))
    assert abs(0.8 - WRIST_GAIN * t) < WRIST_LIMIT
    # nothing fits: the turn that ends nearest the middle
    assert pick_turn([3.0, -3.0], 0.0) in (3.0, -3.0)


@pytest.mark.parametrize("across", [False, True])
def test_grasp_turn_lines_the_fingers_up_with_the_nut_axis_in_either_sense(across):
    for nut_deg in range(-180, 180, 11):
        nut, eef = np.radians(nut_deg), np.radians(90.0)
        t = grasp_turn(nut, eef, 0.0, across=across)
        target = nut + (np.pi / 2 if across else 0.0)
        assert abs(wrap_angle(eef + t - target, np.pi)) < 1e-9
        assert abs(t) <= np.pi


def test_square_expert_places_the_nut_on_the_peg():
    """One clean episode in the real NutAssemblySquare env (about 200 steps of 400)."""
    from fgo_studio.sim import make_env
    from fgo_studio.sim.rollout import record_episode

    env = make_env("square", obs_mode="lowdim", seed=0)
    try:
        expert = make_expert("square")
        ep, ok = record_episode(env, expert, rng=np.random.default_rng(1000), render=False, seed=0)
        assert ok
        assert len(ep["action"]) < 300
        sim = env.raw.sim
        nut = sim.data.body_xpos[sim.model.body_name2id(expert.body)]
        peg = sim.data.body_xpos[env.raw.peg1_body_id]
        assert np.all(np.abs(nut[:2] - peg[:2]) < 0.03) and nut[2] < 0.85
    finally:
        env.close()
