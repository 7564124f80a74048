import numpy as np
import torch

from arm_env import ArmSim
from arm_env.adapters.vector_env import ArmVectorEnv
from arm_env.pictures.render import COLORS, log_image, render, save_png
from arm_env.world import reference as ref


def test_vector_env_contract():
    env = ArmVectorEnv(8, "wall", max_episode_steps=5)
    obs, info = env.reset(seed=3)
    assert obs.shape == (8, 10) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert env.single_action_space.shape == (3,) and env.action_space.shape == (8, 3)
    again, _ = ArmVectorEnv(8, "wall", max_episode_steps=5).reset(seed=3)
    np.testing.assert_array_equal(obs, again)
    assert env.metadata["autoreset_mode"].name == "NEXT_STEP"
    for _t in range(5):
        obs, reward, terminated, truncated, info = env.step(np.zeros((8, 3), np.float32))
        assert reward.shape == (8,) and terminated.dtype == bool
    assert truncated.all() and not terminated.any()  # standing still never reaches the goal
    obs, reward, terminated, truncated, info = env.step(np.zeros((8, 3), np.float32))
    assert (reward == 0).all() and not truncated.any()  # the autoreset step
    # the sim's own observation pieces
    q = torch.from_numpy(obs[:, :3])
    np.testing.assert_allclose(obs[:, -1], env.sim.distance(q).numpy(), rtol=1e-6)
    # joints after the base and the tip, (x, y) each, against kinematics computed apart
    lengths = np.array(env.sim.params.lengths)
    for row in obs:
        points = ref.forward_kinematics(row[:3].astype(np.float64), lengths)[1:]
        np.testing.assert_allclose(row[3:9], points.reshape(-1), atol=2e-5)


def test_vector_env_terminates_at_the_goal():
    env = ArmVectorEnv(1, "open", max_episode_steps=50)
    sim = env.sim
    candidates = sim.sample_free(20000, torch.Generator().manual_seed(0))
    inside = candidates[sim.reached(candidates)]
    dq = torch.full((3,), 0.1)
    starts = inside - dq
    ok = ~sim.reached(starts) & ~sim.collides(starts) & sim.reached(sim.step(starts, dq).q)
    start = starts[ok][0]
    obs, _ = env.reset(options={"q": start})
    np.testing.assert_allclose(obs[0, :3], start.numpy(), rtol=1e-6)
    obs, reward, terminated, truncated, info = env.step(dq.numpy()[None])
    assert terminated.tolist() == [True] and not truncated.any()
    obs, reward, terminated, truncated, info = env.step(dq.numpy()[None])
    assert reward.tolist() == [0.0] and not terminated.any()  # reset on the next step


def test_render_draws_map_goal_and_arm(tmp_path):
    sim = ArmSim("wall")
    q = sim.sample_free(2, torch.Generator().manual_seed(0))
    trajectory = torch.stack([q[0] + 0.05 * k for k in range(10)])
    image = render(sim, q=q, trajectory=trajectory, cell_pixels=10)
    assert image.shape == (200, 200, 3) and image.dtype == np.uint8
    colors = {tuple(p) for p in image.reshape(-1, 3)}
    for name in ("obstacle", "goal", "arm", "trajectory", "base"):
        assert COLORS[name] in colors, name
    goal_pixel = image[10 * 10 + 5, 3 * 10 + 5]
    assert tuple(goal_pixel) == COLORS["goal"]
    path = save_png(image, tmp_path / "a" / "wall.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    class Writer:
        def add_image(self, tag, tensor, step, dataformats):
            self.got = (tag, tuple(tensor.shape), dataformats)

    writer = Writer()
    log_image(writer, "arm/pose", image)
    assert writer.got == ("arm/pose", (200, 200, 3), "HWC")
