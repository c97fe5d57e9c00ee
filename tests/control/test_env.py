import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import control.envs  # noqa: F401  (registers the ids)
from control.envs import OBSERVATION_FIELDS, OccludedPushEnv
from control.sim import CameraRegion, ConfigError, Scene
from perception.detector import MISS, Detection


@pytest.fixture(scope="module")
def env():
    e = gym.make("OccludedPushDistractors-v0").unwrapped
    yield e
    e.close()


def _rollout(env, seed, n=25):
    obs, _ = env.reset(seed=seed)
    act_rng = np.random.default_rng(seed)
    trace = [obs]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(act_rng.uniform(-1, 1, 4))
        trace.append((obs, r, term, trunc, info["visible_fraction"], info["detected"]))
        if term or trunc:
            obs, _ = env.reset()
            trace.append(obs)
    return trace


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


def test_gymnasium_check_env_passes():
    for env_id in control.envs.ENV_IDS:
        for mode in ("static", "active", "random"):
            e = gym.make(env_id, camera_mode=mode).unwrapped
            check_env(e, skip_render_check=True)
            e.close()


def test_goal_env_contract(env):
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation", "image", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (len(OBSERVATION_FIELDS),)
    assert obs["image"].dtype == np.uint8 and obs["image"].shape == (64, 64, 3)
    np.testing.assert_allclose(obs["achieved_goal"], info["cube_xy"], atol=1e-6)  # the TRUE cube xy
    for key in ("is_success", "visible_fraction", "detected", "cube_xy"):
        assert key in info
    assert env.action_space.shape == (4,)


def test_same_seed_gives_identical_rollouts_images_included(env):
    assert _same(_rollout(env, 3), _rollout(env, 3))
    assert not _same(_rollout(env, 3), _rollout(env, 4))


def test_resets_randomise(env):
    starts = [env.reset(seed=s)[0] for s in range(5)] + [env.reset()[0] for _ in range(5)]
    cubes = {tuple(np.round(o["achieved_goal"], 4)) for o in starts}
    goals = {tuple(np.round(o["desired_goal"], 4)) for o in starts}
    assert len(cubes) == 10 and len(goals) == 10


def test_pickling_round_trips(env):
    env.reset(seed=11)
    for _ in range(3):
        env.step(np.full(4, 0.3))
    clone = pickle.loads(pickle.dumps(env))
    actions = np.random.default_rng(0).uniform(-1, 1, (8, 4))
    for a in actions:
        o1, r1, t1, u1, _ = env.step(a)
        o2, r2, t2, u2, _ = clone.step(a)
        assert _same(o1, o2) and (r1, t1, u1) == (r2, t2, u2)
    clone.close()


@pytest.mark.parametrize("visibility_reward", [0.0, 0.25])
def test_step_reward_equals_batched_compute_reward(visibility_reward):
    e = OccludedPushEnv(with_distractors=True, visibility_reward=visibility_reward)
    e.reset(seed=5)
    ag, dg, infos, rewards, terms = [], [], [], [], []
    rng = np.random.default_rng(5)
    for _ in range(30):
        obs, r, term, trunc, info = e.step(rng.uniform(-1, 1, 4))
        ag.append(obs["achieved_goal"]); dg.append(obs["desired_goal"]); infos.append(info)
        rewards.append(r); terms.append(term)
        if term or trunc:
            e.reset()
    # A constructed scene whose goal is reached on the first step: the success branch (reward 0,
    # terminated) must agree between step() and compute_reward too, not only the -1 branch.
    cfg = e.config.world
    cube = np.array(cfg.region_center_xy_m, float)
    n_slots = len(cfg.distractors)
    scene = Scene(cube, cube + [0.005, 0.0], cube + [0.15, 0.1], np.array(cfg.camera_start_xy, float),
                  (False,) * n_slots, np.zeros((n_slots, 2)), np.zeros((n_slots, 3)))
    e.reset(seed=5, options={"scene": scene})
    obs, r, term, trunc, info = e.step(np.zeros(4))
    assert term and not trunc and info["is_success"]
    assert r == visibility_reward * info["detected"]  # 0 for reaching the goal, plus the bonus
    ag.append(obs["achieved_goal"]); dg.append(obs["desired_goal"]); infos.append(info)
    rewards.append(r); terms.append(term)
    assert terms.count(True) >= 1 and min(rewards) < 0  # both branches are in what is compared below
    ag, dg = np.array(ag), np.array(dg)
    np.testing.assert_array_equal(e.compute_reward(ag, dg, infos), rewards)
    batched_info = {"detected": np.array([i["detected"] for i in infos])}
    np.testing.assert_array_equal(e.compute_reward(ag, dg, batched_info), rewards)
    np.testing.assert_array_equal(e.compute_terminated(ag, dg, infos), terms)
    # relabelled goals: the achieved goal itself is a success (reward 0 + visibility bonus)
    relabelled = e.compute_reward(ag, ag, infos)
    np.testing.assert_array_equal(relabelled, visibility_reward * batched_info["detected"])
    assert not np.any(e.compute_truncated(ag, dg, infos))
    if visibility_reward:
        with pytest.raises(KeyError, match="detected"):
            e.compute_reward(ag, dg, {})
    e.close()


def test_success_terminates_with_zero_reward():
    e = OccludedPushEnv()
    e.reset(seed=0)
    cfg = e.config.world
    cube = np.array(cfg.region_center_xy_m)
    scene = Scene(cube, cube + [0.01, 0.0], cube + [0.15, 0.1], np.array(cfg.camera_start_xy),
                  (False, False, False), np.zeros((3, 2)), np.zeros((3, 3)))
    e.reset(seed=0, options={"scene": scene})
    obs, r, term, trunc, info = e.step(np.zeros(4))
    assert term and not trunc and r == 0.0 and info["is_success"]
    e.close()


def test_time_out_is_truncation(env):
    env.reset(seed=1)
    n = env.config.max_episode_steps
    truncs = []
    for t in range(n):
        _, r, term, trunc, _ = env.step(np.zeros(4))
        assert not term and r == -1.0
        truncs.append(trunc)
    # truncated exactly on the last step: never earlier
    assert truncs == [False] * (n - 1) + [True], f"truncated at steps {[t + 1 for t, u in enumerate(truncs) if u]} of {n}"


def test_camera_never_leaves_its_allowed_region(env):
    region = CameraRegion.of(env.config.world)
    rng = np.random.default_rng(2)
    env.reset(seed=2)
    for i in range(300):
        direction = np.array([1.0, 0.2]) if i % 100 < 50 else rng.uniform(-1, 1, 2)
        obs, _, term, trunc, _ = env.step(np.concatenate([rng.uniform(-1, 1, 2), direction]))
        assert region.contains(obs["observation"][4:6], tol=1e-5)
        if term or trunc:
            env.reset()


def test_camera_modes():
    static = OccludedPushEnv(camera_mode="static")
    obs0, _ = static.reset(seed=0)
    obs, _, _, _, info = static.step(np.array([0, 0, 1.0, 1.0]))
    np.testing.assert_array_equal(obs["observation"][4:6], obs0["observation"][4:6])
    rand = OccludedPushEnv(camera_mode="random")
    rand.reset(seed=0)
    executed = [rand.step(np.zeros(4))[4]["executed_camera_action"] for _ in range(10)]
    assert np.std(executed) > 0.3  # uniform in [-1, 1] whatever the agent asked
    active = OccludedPushEnv(camera_mode="active")
    obs0, _ = active.reset(seed=0)
    obs, *_ = active.step(np.array([0, 0, 0.5, -0.5]))
    np.testing.assert_allclose(obs["observation"][4:6] - obs0["observation"][4:6], [0.03, -0.03], atol=1e-6)
    for e in (static, rand, active):
        e.close()


class _NeverDetects:
    def reset(self, rng):
        pass

    def detect(self, frame):
        return MISS


class _AlwaysAt:
    def __init__(self, box):
        self.box = np.asarray(box, float)

    def reset(self, rng):
        pass

    def detect(self, frame):
        return Detection(True, self.box, 0.99)


def test_injected_detector_drives_the_estimate():
    blind = OccludedPushEnv(detector=_NeverDetects())
    obs, info = blind.reset(seed=0)
    # nothing detected yet: the estimate is the gripper xy (docs/spec.md)
    np.testing.assert_array_equal(obs["observation"][2:4], obs["observation"][0:2])
    assert obs["observation"][6] == 0.0 and not info["detected"]
    blind.close()
    # a detector that reports the true amodal box: estimate within 2.5 cm of the cube
    from perception.detector import SimulatedDetector, SimulatedDetectorParams, PiecewiseLinear

    perfect = SimulatedDetector(SimulatedDetectorParams(PiecewiseLinear((0.0, 1.0), (1.0, 1.0)), PiecewiseLinear((0.0, 1.0), (0.0, 0.0))))
    e = OccludedPushEnv(detector=perfect)
    obs, info = e.reset(seed=0)
    assert info["visible_fraction"] > 0.9
    assert np.linalg.norm(obs["observation"][2:4] - obs["achieved_goal"]) < 0.025
    e.close()


def test_estimate_is_kept_on_a_miss():
    e = OccludedPushEnv(detector=_AlwaysAt([30, 30, 40, 40]))
    obs, _ = e.reset(seed=0)
    est = obs["observation"][2:4].copy()
    e.detector = _NeverDetects()
    obs, _, _, _, info = e.step(np.array([0.5, 0.5, 0, 0]))
    np.testing.assert_array_equal(obs["observation"][2:4], est)
    assert not info["detected"]
    e.close()


def test_memory_age_counts_the_steps_since_the_estimate_was_detected():
    e = OccludedPushEnv(detector=_AlwaysAt([30, 30, 40, 40]), memory="age", privileged_state=True)
    fields = e.observation_fields
    assert fields[: len(OBSERVATION_FIELDS)] == OBSERVATION_FIELDS and fields[-1] == "estimate_age"
    obs, _ = e.reset(seed=0)
    assert obs["observation"].shape == (len(fields),) and obs["observation"][-1] == 0.0
    est = obs["observation"][2:4].copy()
    e.detector = _NeverDetects()
    T = e.config.max_episode_steps
    for k in range(1, 4):
        obs, *_ = e.step(np.array([0.5, 0.5, 0, 0]))
        assert obs["observation"][-1] == pytest.approx(k / T)
        assert obs["observation"][-1] == obs["privileged"][e.privileged_fields.index("steps_since_detection")]
        np.testing.assert_array_equal(obs["observation"][2:4], est)  # 'age' holds the estimate as 'none' does
    e.close()
    blind = OccludedPushEnv(detector=_NeverDetects(), memory="age")
    assert blind.reset(seed=0)[0]["observation"][-1] == 1.0  # nothing detected yet
    blind.close()


def test_memory_none_observes_what_the_paper_does(env):
    assert env.config.memory == "none" and env.observation_fields == OBSERVATION_FIELDS


def test_the_filter_pushes_an_estimate_that_the_grippers_move_runs_into_and_leaves_the_others():
    e = OccludedPushEnv(memory="filter")
    e.reset(seed=0)
    r, k = e.config.memory_contact_m, e.config.memory_push_gain
    e._last_gripper = np.array([1.2, 0.7])
    g = np.array([1.25, 0.7])  # a 5 cm move along +x
    ahead = np.array([1.28, 0.7])  # 8 cm ahead of the start: the gripper touches it after 8 cm - r
    contact = max(0.08 - r, 0.0)
    np.testing.assert_allclose(e._pushed(ahead, g), ahead + [k * (0.05 - contact), 0.0])
    np.testing.assert_array_equal(e._pushed(np.array([1.2, 0.7 + r + 0.001]), g), [1.2, 0.7 + r + 0.001])  # beside
    np.testing.assert_array_equal(e._pushed(np.array([1.15, 0.7]), g), [1.15, 0.7])  # behind the move
    np.testing.assert_array_equal(e._pushed(np.array([1.35, 0.7]), g), [1.35, 0.7])  # beyond its reach
    e._last_gripper = g.copy()
    np.testing.assert_array_equal(e._pushed(ahead, g), ahead)  # no move, no push
    e.close()


def test_the_filter_moves_only_missed_estimates_and_keeps_them_out_of_the_gripper():
    """The same seed and actions with 'age' and 'filter': the same estimate on every detected step; on a missed
    step the filter's is the held one or moved along the gripper's move."""
    envs = {m: OccludedPushEnv(memory=m) for m in ("age", "filter")}
    rng = np.random.default_rng(0)
    pushed = 0
    for seed in range(4):
        obs = {m: e.reset(seed=seed)[0] for m, e in envs.items()}
        for _ in range(20):
            a = np.clip(np.r_[obs["age"]["observation"][2:4] - obs["age"]["observation"][0:2], 0, 0] * 20
                        + rng.normal(0, 0.3, 4), -1, 1)  # towards the estimate: pushes happen
            out = {m: e.step(a) for m, e in envs.items()}
            o, f = out["age"][0]["observation"], out["filter"][0]["observation"]
            if out["age"][4]["detected"]:
                np.testing.assert_array_equal(o[2:4], f[2:4])
            elif not np.array_equal(f[2:4], obs["filter"]["observation"][2:4]):
                move = f[0:2] - obs["filter"]["observation"][0:2]
                assert np.dot(f[2:4] - obs["filter"]["observation"][2:4], move) > 0  # pushed along the move
                pushed += 1
            obs = {m: out[m][0] for m in envs}
            if out["age"][2] or out["age"][3]:
                break
    for e in envs.values():
        e.close()
    assert pushed > 0  # the rollouts did push held estimates


def test_bad_actions_are_refused_with_a_message(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0, np.nan, 0, 0]))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(camera_mode="wobbly"), "camera_mode"),
        (dict(max_episode_steps=0), "max_episode_steps"),
        (dict(success_radius_m=-1.0), "success_radius_m"),
        (dict(substeps=0), "substeps"),
        (dict(camera_stepsize=1), "unknown option"),
        (dict(lift_plane_height_m=1.0), "lift_plane_height_m"),
        (dict(memory="gru"), "memory"),
        (dict(memory="filter", memory_contact_m=0.0), "memory_contact_m"),
        (dict(memory="filter", memory_push_gain=-1.0), "memory_push_gain"),
    ],
)
def test_bad_config_is_refused_with_a_message(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        OccludedPushEnv(**kwargs)


def test_visibility_reward_is_added_when_detected():
    e = OccludedPushEnv(visibility_reward=0.25)
    e.reset(seed=0)
    _, r, term, _, info = e.step(np.zeros(4))
    assert r == pytest.approx(-1.0 + 0.25 * info["detected"])
    e.close()


def test_the_estimate_reward_pays_what_a_step_brings_the_estimate_closer_and_sums_to_first_minus_last_error():
    """PushEnvConfig.estimate_reward: each step's term is estimate_reward x (error before - error after); over an
    episode the terms telescope; a detection that replaces a stale estimate is paid, a missed push costs; HER's
    recomputation from the stored info gives the step's reward."""
    k = 5.0
    e = OccludedPushEnv(with_distractors=True, estimate_reward=k, memory="age", render_images=False)
    assert e.reward_info_keys == ("estimate_gain",)
    low, high = e.reward_range_per_episode()
    assert low < 0 < high and high == pytest.approx(-low)
    rng = np.random.default_rng(3)
    paid_detection = costly_miss = 0
    for seed in range(6):
        obs, info = e.reset(seed=seed)
        error = lambda o: float(np.linalg.norm(o["observation"][2:4] - o["achieved_goal"]))  # noqa: E731
        first, gains, stale = error(obs), [], obs["observation"][-1] > 0
        assert info["estimate_gain"] == 0.0
        for _ in range(20):
            before = error(obs)
            obs, r, term, trunc, info = e.step(rng.uniform(-1, 1, 4))
            assert info["estimate_gain"] == pytest.approx(before - error(obs), abs=1e-6)
            base = 0.0 if term else -1.0
            assert r == pytest.approx(base + k * info["estimate_gain"])
            assert float(e.compute_reward(obs["achieved_goal"], obs["desired_goal"], {"estimate_gain": np.array(
                info["estimate_gain"])})) == pytest.approx(r)
            paid_detection += info["detected"] and stale and info["estimate_gain"] > 0
            costly_miss += (not info["detected"]) and info["estimate_gain"] < 0
            stale = not info["detected"]
            gains.append(info["estimate_gain"])
            if term or trunc:
                break
        assert sum(gains) == pytest.approx(first - error(obs), abs=1e-5)
        assert abs(sum(gains)) <= high / k
    assert paid_detection > 0 and costly_miss > 0
    with pytest.raises(KeyError, match="estimate_gain"):
        e.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})
    e.close()
    plain = OccludedPushEnv(visibility_reward=0.25)
    assert plain.reward_info_keys == ("detected",) and plain.reward_range_per_episode() == (0.0, 0.0)
    plain.close()
    with pytest.raises(ConfigError, match="estimate_reward"):
        OccludedPushEnv(estimate_reward=float("nan"))


def test_state_only_setting_observes_the_true_cube_and_no_image():
    e = gym.make("OccludedPushState-v0").unwrapped
    check_env(e, skip_render_check=True)
    obs, info = e.reset(seed=0)
    assert "image" not in obs
    np.testing.assert_allclose(obs["observation"][2:4], obs["achieved_goal"], atol=1e-6)
    obs, *_ = e.step(np.array([0.5, 0.5, 0.0, 0.0]))
    np.testing.assert_allclose(obs["observation"][2:4], obs["achieved_goal"], atol=1e-6)
    e.close()


def test_without_rendering_the_image_is_black_and_everything_else_the_same(monkeypatch):
    drawn, blank = OccludedPushEnv(), OccludedPushEnv(render_images=False)
    calls = []
    render = blank.world.render_rgb
    monkeypatch.setattr(blank.world, "render_rgb", lambda *a, **k: calls.append(1) or render(*a, **k))
    a, b = drawn.reset(seed=5)[0], blank.reset(seed=5)[0]
    rng = np.random.default_rng(0)
    for _ in range(6):
        assert not b["image"].any() and a["image"].any()
        np.testing.assert_array_equal(a["observation"], b["observation"])
        act = rng.uniform(-1, 1, 4)
        (a, ra, *_), (b, rb, *_) = drawn.step(act), blank.step(act)
        assert ra == rb
    assert not calls
    drawn.close(), blank.close()


def test_a_detector_that_reads_images_is_refused_without_rendering():
    with pytest.raises(ConfigError, match="render_images=False"):
        OccludedPushEnv(detector=_NeverDetects(), render_images=False)


def test_a_torch_optimiser_after_a_closed_env_does_not_crash():
    """A process with torch that renders, closes and collects an env, then builds its first optimiser (which
    imports torch._dynamo and triton) ran into a segmentation fault; control.sim.world loads the compiler first."""
    import subprocess
    import sys

    code = ("import gc, torch, numpy as np\n"
            "from control.envs import OccludedPushEnv\n"
            "def run():\n"
            "    e = OccludedPushEnv()\n"
            "    e.reset(seed=0)\n"
            "    e.step(np.zeros(4))\n"
            "    e.close()\n"
            "run(); gc.collect()\n"
            "torch.optim.Adam(torch.nn.Linear(2, 2).parameters())\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
