"""Gymnasium conformance, seeding and single-vs-batched parity of the simulator envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import mapless.sim
from mapless.runtime.contract import STATE_DIM, Contract
from mapless.sim.env import make_env, make_vec_env
from mapless.sim.errors import SimError


@pytest.mark.parametrize("scenario", ["paper", "easy", "procedural"])
def test_check_env_passes(scenario: str) -> None:
    env = make_env(scenario, render_mode="rgb_array")
    check_env(env)  # includes the render check
    frame = env.render()
    assert frame is not None and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_observation_is_the_contract_state() -> None:
    env = make_env("paper")
    obs, info = env.reset(seed=5)
    assert obs.shape == (STATE_DIM,) and obs.dtype == np.float32
    low, high = Contract().state_bounds()
    assert np.all(obs >= low) and np.all(obs <= high)
    assert obs[9] == pytest.approx(min(info["goal_distance"] / 5.0, 1.0), abs=1e-6)
    assert env.action_space.shape == (2,)
    assert env.contract.fingerprint == Contract().fingerprint
    obs2, *_ = env.step(np.array([0.25, -0.5], np.float32))
    assert obs2[12:] == pytest.approx([0.25, -0.5])  # previous action after the contract


def test_same_seed_same_episode_and_different_seed_differs() -> None:
    def run(seed: int) -> np.ndarray:
        env = make_env("procedural", randomization="training", moving_obstacles=2)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(60):
            obs, _r, te, tr, _i = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            out.append(obs)
            if te or tr:
                obs, _ = env.reset()
        return np.array(out)

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize(
    "config",
    [
        {"scenario": "paper"},
        {"scenario": "procedural", "randomization": "training", "moving_obstacles": 2},
        # make train's recipe (--recipe transfer): geodesic reward, frontal sensor
        {
            "scenario": "procedural",
            "randomization": "training",
            "reward": "geodesic",
            "sensor": "lds01_frontal",
        },
    ],
)
def test_single_and_batched_envs_agree_exactly(config: dict) -> None:
    n, steps, seed = 3, 200, 40
    rng = np.random.default_rng(1)
    actions = rng.uniform(0.0, 1.0, size=(steps, n, 2)).astype(np.float32)
    venv = make_vec_env(num_envs=n, **config)
    obs, _ = venv.reset(seed=seed)
    v_obs, v_rew, v_term, v_trunc, v_info = [obs], [], [], [], []
    for t in range(steps):
        obs, rew, term, trunc, info = venv.step(actions[t])
        v_obs.append(obs)
        v_rew.append(rew)
        v_term.append(term)
        v_trunc.append(trunc)
        v_info.append(info)
    v_obs_a = np.array(v_obs)
    for i in range(n):
        env = make_env(**config)
        obs, _ = env.reset(seed=seed + i)
        s_obs = [obs]
        for t in range(steps):
            obs, rew, term, trunc, info = env.step(actions[t, i])
            assert rew == v_rew[t][i] and term == v_term[t][i] and trunc == v_trunc[t][i]
            assert type(rew) is float and type(term) is bool and type(trunc) is bool
            for key, value in info.items():  # Python scalars equal to the batch's row
                assert value == v_info[t][key][i] and type(value) is type(v_info[t][key][i].item())
            if term or trunc:
                obs, _ = env.reset()
            s_obs.append(obs)
        assert np.array_equal(np.array(s_obs), v_obs_a[:, i])
    assert any(np.any(t) for t in v_term)  # the comparison covered at least one autoreset


def test_vector_autoreset_same_step_and_info_arrays() -> None:
    venv = make_vec_env("easy", num_envs=4)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, info = venv.reset(seed=0)
    assert obs.shape == (4, STATE_DIM)
    seen_done = False
    for _ in range(300):
        obs, _r, term, trunc, info = venv.step(np.tile([[1.0, 1.0]], (4, 1)).astype(np.float32))
        for key in ("episode_outcome", "episode_return", "episode_length", "goal_distance"):
            assert info[key].shape == (4,)
        done = term | trunc
        assert np.array_equal(info["_final_obs"], done)
        assert np.array_equal(info["episode_outcome"] != 0, done)
        if done.any():
            seen_done = True
            i = int(np.flatnonzero(done)[0])
            assert info["final_obs"][i].shape == (STATE_DIM,)
            assert not np.array_equal(info["final_obs"][i], obs[i])  # obs is the new episode
            assert info["episode_length"][i] >= 1
            assert (info["episode_outcome"][i] == 3) == trunc[i]
            break
    assert seen_done


def test_truncation_is_the_time_limit_and_termination_is_goal_or_collision() -> None:
    env = make_env("easy", max_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(5)]
    assert flags[:4] == [(False, False)] * 4 and flags[4] == (False, True)
    info = env.step(np.zeros(2, np.float32))[4]  # stepping past the end keeps counting
    assert info["episode_length"] == 6
    env = make_env("easy", start=(0.0, 0.0, 0.0), goal=(0.6, 0.0))
    env.reset(seed=0)
    for _ in range(40):
        _o, r, term, trunc, info = env.step(np.ones(2, np.float32))
        if term:
            break
    assert term and not trunc and info["is_success"] and info["episode_outcome"] == 1
    assert info["goal_distance"] <= 0.2 and r == pytest.approx(10.0)


def test_registered_ids_and_vector_entry_point() -> None:
    assert mapless.sim is not None
    env = gym.make("mapless/NavEasy-v0")
    assert env.reset(seed=0)[0].shape == (STATE_DIM,)
    venv = gym.make_vec("mapless/NavPaper-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert venv.reset(seed=0)[0].shape == (2, STATE_DIM)


def test_bad_options_name_what_is_wrong() -> None:
    with pytest.raises(SimError, match="unknown simulator options"):
        make_env("paper", colour="red")
    with pytest.raises(SimError, match="unknown scenario"):
        make_env("moon")
    with pytest.raises(SimError, match="map_yaml"):
        make_env("map")
    with pytest.raises(SimError, match="unknown reward"):
        make_env("paper", reward="best")
    with pytest.raises(SimError, match="unknown sensor profile"):
        make_env("paper", sensor="kinect")
    with pytest.raises(SimError, match="reset"):
        make_env("paper").step(np.zeros(2, np.float32))


def test_worker_process_gives_identical_results() -> None:
    n, steps = 6, 60
    actions = np.random.default_rng(3).uniform(0, 1, size=(steps, n, 2)).astype(np.float32)
    out = {}
    for workers in (1, 2):
        venv = make_vec_env("easy", num_envs=n, num_workers=workers)
        try:
            obs, _ = venv.reset(seed=11)
            seq = [obs]
            finals = 0
            for t in range(steps):
                obs, rew, _term, _trunc, info = venv.step(actions[t])
                seq.append(np.concatenate([obs, rew[:, None]], axis=1))
                finals += int(info["_final_obs"].sum())
            out[workers] = (np.concatenate(seq[1:]), finals)
        finally:
            venv.close()
    assert np.array_equal(out[1][0], out[2][0]) and out[1][1] == out[2][1]


def test_vec_env_renders_one_frame_per_env() -> None:
    env = make_vec_env("paper", num_envs=2, render_mode="rgb_array")
    env.reset(seed=0)
    frames = env.render()
    assert frames is not None and len(frames) == 2
    assert all(f.ndim == 3 and f.shape[2] == 3 and f.dtype == np.uint8 for f in frames)
    env.close()
