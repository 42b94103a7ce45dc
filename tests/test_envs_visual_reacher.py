"""Tests for the visual Reacher (mamba_rl.envs.families.visual_reacher.env) and the reacher's fast top camera (reacher.TopCamera)."""

import numpy as np
import pytest

pytest.importorskip("dm_control")

import gymnasium  # noqa: E402

from env_checks import assert_seeding_reproduces, check_registered_env, run_whole_meta_episode  # noqa: E402
from mamba_rl.envs import make_vector  # noqa: E402
from mamba_rl.envs.meta import MetaEpisode  # noqa: E402
from mamba_rl.envs.families.reacher.env import FAST_RENDER, STOCK_RENDER, ReacherN, TopCamera  # noqa: E402
from mamba_rl.envs.families.reacher.policy import reference_policy_returns  # noqa: E402
from mamba_rl.envs.registry import canonical_id, list_envs  # noqa: E402
from mamba_rl.envs.families.visual_reacher.env import VisualReacher  # noqa: E402
from mamba_rl.viz.trajectories import draw_scripted_meta_episode  # noqa: E402

POSES = [(0.0, 0.0), (np.pi / 2, 0.0), (0.3, 1.2), (2.0, -2.5), (-1.0, 0.2), (3.0, 2.7)]  # shoulder, wrist


@pytest.fixture(scope="module")
def env():
    """One visual Reacher (one OpenGL context) for the tests that only place the arm and step it."""
    try:
        env = VisualReacher(sub_episode_length=30)
        env.reset(seed=0)
    except RuntimeError as error:
        pytest.skip(f"no headless OpenGL here: {error}")
    yield env
    env.close()


def arm_pixels(image):
    """bool[64, 64]: the arm's orange-yellow pixels (the floor and walls are blue-grey: red < 120)."""
    red, blue = image[..., 0].astype(int), image[..., 2].astype(int)
    return (red > 120) & (red > blue + 40)


def test_observation_is_a_64x64_rgb_image_and_the_state_is_in_info(env):
    assert env.observation_space == gymnasium.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    assert (env.sub_episode_length, env.num_sub_episodes) == (30, 2)
    image, info = env.reset()
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8 and env.observation_space.contains(image)
    np.testing.assert_allclose(info["state"], [0.12, 0.12, 0.0, 0.0], atol=1e-6)  # the start pose, at rest
    image, _, _, _, info = env.step(np.array([1.0, -1.0], np.float32))
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    assert info["state"].dtype == np.float32 and info["state"].shape == (4,)
    np.testing.assert_array_equal(info["state"], env.state())
    np.testing.assert_array_equal(env.render(), image)  # render() shows the observation


def test_images_show_the_arm_where_it_is(env):
    """About 100 pixels per metre around the centre, +x to the right, +y up; moving the arm changes the image."""
    env.set_joint_state((0.0, 0.0))  # straight along +x: fingertip at (0.24, 0)
    along_x = env.render()
    rows, columns = np.nonzero(arm_pixels(along_x))
    assert set(rows) <= {30, 31, 32, 33} and columns.min() >= 31 and columns.max() >= 54
    env.set_joint_state((np.pi / 2, 0.0))  # straight along +y: fingertip at (0, 0.24)
    along_y = env.render()
    rows, columns = np.nonzero(arm_pixels(along_y))
    assert set(columns) <= {30, 31, 32, 33} and rows.max() <= 33 and rows.min() <= 9
    env.set_joint_state((np.pi / 2, 0.02))  # the fingertip moves by ~5 mm: still a different image
    assert not np.array_equal(env.render(), along_y)
    assert np.array_equal(env.render(), env.render())  # and the same state renders the same image


def test_the_goal_is_not_visible(env):
    """Two tasks, the same actions: the same images at every step, though one goal pays and the other not."""
    actions = np.random.default_rng(0).uniform(-1, 1, (25, 2)).astype(np.float32)
    runs = []
    for goal in ([0.12, 0.12], [-0.15, -0.1]):  # the first goal lies under the fingertip's start
        images = [env.reset(options={"task": np.array([goal], np.float32)})[0]]
        rewards = []
        for action in actions:
            image, reward, *_ = env.step(action)
            images.append(image)
            rewards.append(reward)
        runs.append((np.stack(images), np.array(rewards)))
    (images_a, rewards_a), (images_b, rewards_b) = runs
    np.testing.assert_array_equal(images_a, images_b)
    assert rewards_a[0] > 0.5 and rewards_b[0] < 0.0  # the goals differ where it matters
    assert len({image.tobytes() for image in images_a}) > 15  # the arm moved


def test_state_and_reward_match_reacher_1_step_for_step():
    task = np.array([[0.05, 0.1]], np.float32)
    visual, state_env = VisualReacher(sub_episode_length=40), ReacherN(num_goals=1, sub_episode_length=40)
    rng = np.random.default_rng(2)
    for sub_episode in range(2):  # the second reset puts both arms back at the start
        _, info = visual.reset(seed=sub_episode, options={"task": task})
        state, _ = state_env.reset(seed=sub_episode, options={"task": task})
        np.testing.assert_array_equal(info["state"], state)
        for step in range(40):
            action = rng.uniform(-1.2, 1.2, 2).astype(np.float32)
            _, reward, terminated, truncated, info = visual.step(action)
            state, expected_reward, expected_terminated, expected_truncated, _ = state_env.step(action)
            np.testing.assert_array_equal(info["state"], state)
            assert reward == expected_reward and terminated == expected_terminated
            assert truncated == expected_truncated == (step == 39)
    visual.close()


def test_seeding_reproduces():
    def run(seed):
        meta = MetaEpisode(VisualReacher(sub_episode_length=8))
        obs, info = meta.reset(seed=seed)
        rng = np.random.default_rng(0)
        images = [obs["image"]] + [meta.step(rng.uniform(-1, 1, 2).astype(np.float32))[0]["image"] for _ in range(12)]
        meta.close()
        return np.asarray(info["task"]), np.stack(images)

    tasks, images = assert_seeding_reproduces(run, seed=3, other_seed=4)
    assert images.shape == (13, 64, 64, 3)


def test_gymnasium_checker_passes():
    check_registered_env("mamba_rl/VisualReacher-v0")


def test_meta_episode_over_the_visual_reacher():
    """K = 2 sub-episodes of T = 15: the image beside [last reward, t / H]; the arm back at the start at t = 15."""
    meta = MetaEpisode(VisualReacher(sub_episode_length=15))
    assert (meta.num_sub_episodes, meta.meta_episode_length) == (2, 30)
    obs, info = meta.reset(seed=0, options={"task": np.array([[0.12, 0.12]], np.float32)})
    start_image = obs["image"]
    np.testing.assert_array_equal(obs["vector"], [0.0, 0.0])
    rng = np.random.default_rng(1)
    for t in range(1, 31):
        obs, reward, terminated, truncated, info = meta.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
        np.testing.assert_allclose(obs["vector"], [reward, t / 30], rtol=1e-6)
        assert info["sub_episode_start"] == (t == 15) and truncated == (t == 30) and not terminated
        if t == 15:
            np.testing.assert_array_equal(obs["image"], start_image)
            assert "final_sub_episode_obs" in info and info["sub_episode"] == 1
    meta.close()


def test_vector_env_runs_whole_meta_episodes():
    vector = make_vector("VisualReacher", num_envs=2, seed=0, sub_episode_length=10)
    obs = vector.reset()
    assert obs["image"].shape == (2, 64, 64, 3) and obs["vector"].shape == (2, 2)
    assert vector.meta_episode_length == 20
    run_whole_meta_episode(vector, obs, lambda rng: rng.uniform(-1, 1, (2, 2)).astype(np.float32), 19,
                           np.zeros((2, 2), np.float32))


def test_listed_with_its_alias():
    rows = {row["alias"]: row for row in list_envs()}
    assert canonical_id("VisualReacher") == "mamba_rl/VisualReacher-v0"
    assert (rows["VisualReacher"]["T"], rows["VisualReacher"]["K"]) == (300, 2)
    assert "(64, 64, 3)" in rows["VisualReacher"]["observation_space"]
    default = gymnasium.make("mamba_rl/VisualReacher-v0").unwrapped
    assert (default.sub_episode_length, default.num_sub_episodes, default.num_goals) == (300, 2, 1)


def test_fast_render_settings_keep_the_view():
    """FAST_RENDER against reacher.xml's own settings, arm in several poses: the same arm, nearly the same pixels."""
    stock_env, fast_env = ReacherN(1), ReacherN(1)
    stock, fast = TopCamera(stock_env.physics, settings=STOCK_RENDER), TopCamera(fast_env.physics, settings=FAST_RENDER)
    for pose in POSES:
        stock_env.set_joint_state(pose)
        fast_env.set_joint_state(pose)
        stock_image, fast_image = stock.render(), fast.render()
        stock_arm, fast_arm = arm_pixels(stock_image).sum(), arm_pixels(fast_image).sum()
        assert stock_arm > 25 and abs(fast_arm - stock_arm) <= 0.2 * stock_arm
        assert (arm_pixels(stock_image) & arm_pixels(fast_image)).sum() >= 0.7 * stock_arm  # in the same place
        assert np.abs(fast_image.astype(int) - stock_image).mean() < 4.0  # of 255, over the whole image
    model = fast_env.physics.model.ptr
    assert (model.vis.global_.offwidth, model.vis.quality.offsamples, model.vis.quality.shadowsize) == (64, 0, 256)
    assert stock_env.physics.model.ptr.vis.quality.shadowsize == 2048  # STOCK_RENDER left the model as it was
    stock.close()
    fast.close()


def test_picture_and_scripted_policy_on_the_exposed_state(tmp_path):
    """The visual picture's return = Reacher-1's first two sub-episodes on the same task (same physics, policy)."""
    result = draw_scripted_meta_episode("mamba_rl/VisualReacher-v0", 5, tmp_path / "visual.png")
    assert result["path"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    state_returns = reference_policy_returns(1, num_tasks=1, seed=5)[0]  # its first task is the same draw
    np.testing.assert_allclose(result["sub_episode_returns"], state_returns[:2], rtol=1e-9)
    assert result["return"] == pytest.approx(sum(result["sub_episode_returns"])) and result["seed"] == 5
    assert result["sub_episode_returns"][1] > 200  # the second sub-episode goes straight to the found goal
