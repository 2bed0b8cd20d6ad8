"""The scene: curriculum, ground truth, determinism and exact continuation."""

import numpy as np

from pursuit.world.scene import WorldConfig, babbling_target_velocity_sd


def run(world, n, seed=0, actions_seed=1):
    world.start(seed)
    rng = np.random.default_rng(actions_seed)
    steps = [world.observe()]
    for _ in range(n):
        steps.append(world.step(rng.integers(0, 11, size=2)))
    return steps


def test_curriculum_sessions_and_resets(world):
    steps = run(world, 45)
    for s in steps:
        assert s.session_type == (1 if (s.iteration // 20) % 2 == 0 else 2)
        assert s.reset == (s.iteration % 10 == 0)
        if s.reset:
            assert np.allclose(s.proprio[12:], 0.0)  # eye at home (0, 0) and still
    arm = np.array([s.proprio[:4] for s in steps])
    rest = np.asarray(world.cfg.arm_rest.pose_deg)
    type1 = np.array([s.session_type == 1 for s in steps])
    assert np.allclose(arm[type1], rest)  # parked
    assert np.all(np.abs(arm[~type1] - world.cfg.babble.home_deg) <= 12 + 1e-6)  # babbling near home
    assert np.ptp(arm[~type1], axis=0).max() > 0.5


def test_parked_arm_is_out_of_view(world):
    world.start(0)  # iteration 0 is a type-1 session: arm parked
    for eye in ([0, 0], [-40, -30], [40, -30], [0, -30], [40, 30], [-40, 30]):
        world.renderer.set_arm(world.arm_deg)
        world.renderer.set_eye(np.asarray(eye, float))
        world.renderer.render_window()
        assert world.renderer.hand_mask_window().mean() == 0.0, eye


def test_type1_target_is_plane_motion_type2_is_palm(world):
    steps = run(world, 39)
    v1 = np.array([s.target_velocity_deg for s in steps if s.session_type == 1 and not s.reset])
    v2 = np.array([s.target_velocity_deg for s in steps if s.session_type == 2 and not s.reset])
    assert np.abs(v1).max() > 0.05 and np.abs(v2).max() > 0.05  # both targets move
    assert np.abs(v2).max() < 5.0


def test_same_seed_same_observations(world):
    a = run(world, 15, seed=3)
    b = run(world, 15, seed=3)
    c = run(world, 15, seed=4)
    assert all(np.array_equal(x.fine, y.fine) and np.array_equal(x.proprio, y.proprio) for x, y in zip(a, b))
    assert not all(np.array_equal(x.coarse, y.coarse) for x, y in zip(a, c))


def test_state_round_trip_continues_exactly(world):
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 11, size=(30, 2))
    world.start(5)
    for a in actions[:13]:
        world.step(a)
    saved = world.state()
    ref = [world.step(a) for a in actions[13:]]
    world.start(9)  # scramble
    world.step(actions[0])
    world.load_state(saved)
    again = [world.step(a) for a in actions[13:]]
    for x, y in zip(ref, again):
        assert np.array_equal(x.fine, y.fine) and np.array_equal(x.coarse, y.coarse)
        assert np.array_equal(x.proprio, y.proprio) and np.array_equal(x.target_velocity_deg, y.target_velocity_deg)


def test_test_trajectory_starts_with_gaze_on_palm(world):
    arm = np.tile(np.asarray(world.cfg.babble.home_deg, float) + [5, -5, 5, 5], (3, 1))
    step = world.start_test(arm, texture_index=0, distance_m=0.6)
    assert np.allclose(step.proprio[14:], 0.0)  # zero eye velocity
    assert np.linalg.norm(step.gaze_on_palm_m) < 1e-6  # the optical axis goes through the palm centre
    world.end_test()


def test_babbling_speed_is_calibrated_to_the_paper():
    sd = babbling_target_velocity_sd(WorldConfig(), n_samples=10_000)
    assert np.allclose(sd, [0.7337, 0.6387], rtol=0.1), sd


def test_test_trajectory_ignores_the_curriculum(world):
    n = 2 * world.cfg.schedule.reset_it + 5  # crosses reset and session boundaries of the curriculum
    home = np.asarray(world.cfg.babble.home_deg, float)
    arm = home + np.linspace(0, 3, n)[:, None] * np.array([1, -1, 1, 1])
    world.start_test(arm, texture_index=0, distance_m=0.5)
    steps = [world.step(np.array([5, 5])) for _ in range(n - 1)]
    world.end_test()
    assert not any(s.reset for s in steps) and all(s.session_type == 2 for s in steps)
    assert np.allclose([s.proprio[:4] for s in steps], arm[1:], atol=1e-4)


def test_a_scripted_wrist_changes_the_hand_and_is_undone_after_the_test(world):
    home = np.asarray(world.cfg.robot.home_arm_deg, float)
    arm = np.tile(home, (3, 1))
    wrist = np.tile(np.asarray(world.cfg.robot.wrist_deg, float), (3, 1))
    wrist[1:, 2] += 20.0
    still = world.start_test(arm, 0, 0.6)
    world.step(np.array([5, 5]))
    world.end_test()
    first = world.start_test(arm, 0, 0.6, wrist)
    np.testing.assert_array_equal(first.fine, still.fine)  # the wrist moves only from sample 1
    moved = world.step(np.array([5, 5]))
    assert np.abs(moved.fine - still.fine).mean() > 1e-3
    assert np.linalg.norm(moved.target_velocity_deg) > 0.1  # the palm centre moved with the wrist
    world.end_test()
    again = world.start_test(arm, 0, 0.6)
    np.testing.assert_array_equal(again.fine, still.fine)
    world.end_test()


def test_each_step_computes_the_hand_and_eye_poses_once(world, monkeypatch):
    """The world and its renderer share one kinematics, so the gaze on the palm reuses the camera's pose, and the
    plane's placement does not evict it: two forward kinematics per step (the eye; the real or the virtual hand)."""
    from pursuit.world.kinematics import Kinematics

    assert world.kin is world.renderer.kin
    world.start(0)
    world.observe()
    calls = []
    real_fk = Kinematics._fk
    monkeypatch.setattr(Kinematics, "_fk", lambda self, *a, **k: calls.append(1) or real_fk(self, *a, **k))
    rng = np.random.default_rng(1)
    steps = [world.step(rng.integers(0, 11, size=2)) for _ in range(40)]
    assert {s.session_type for s in steps} == {1, 2}
    assert len(calls) <= 2 * 40
