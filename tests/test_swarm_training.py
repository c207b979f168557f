"""Training on swarms: padded steps never reach a batch or the episode statistics, the mean-embedding extractor,
and episodic search with one candidate per swarm copy."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

pytest.importorskip("pettingzoo")
from stable_baselines3.common.vec_env import VecMonitor

from sb3_policysearch import CMAES, GPOMDP, TRPO
from sb3_policysearch.common.episode_buffer import EpisodeRolloutBuffer
from sb3_policysearch.multiagent import ActiveVecMonitor, ParameterSharingVecEnv
from sb3_policysearch.multiagent.envs import rendezvous_v0
from sb3_policysearch.policies import MeanEmbeddingExtractor
from tests.multiagent_envs import DyingAgents

COPY_EPISODE = 4  # DyingAgents: "b" terminates at the copy's step 2, the copy is truncated at step 4


def record_adds(model):
    """Wrap the model's buffer so that every ``add`` call's arguments are kept."""
    calls = []
    buffer = model.rollout_buffer
    original = buffer.add

    def add(*args):
        calls.append([np.array(a, copy=True) for a in args])
        original(*args)

    buffer.add = add
    return calls


def rebuilt_by_hand(model, calls, counted):
    """The same transitions in a fresh buffer, with the rows ``counted(step)`` says (the mask set by hand)."""
    buffer = EpisodeRolloutBuffer(
        model.observation_space, model.action_space, model.n_envs, gamma=model.gamma, gae_lambda=model.gae_lambda
    )
    for step, (obs, actions, rewards, values, log_probs, timesteps, _, ends, terminated, bootstrap) in enumerate(calls):
        buffer.add(obs, actions, rewards, values, log_probs, timesteps, counted(step), ends, terminated, bootstrap)
    last_values = None
    if model.use_critic and model.n_episodes is None:  # the critic's value of the next observations, as collected
        with th.no_grad():
            last_values = model.policy.predict_values(th.as_tensor(model._last_obs)).numpy().ravel()
    return buffer.finish(last_values)


def live_by_hand(n_copies, b_until=None):
    """b's slot pads at the copy's steps 3 and 4: known from the env's schedule, not read from its infos (and,
    with ``b_until``, b's slot idles from that rollout step on)."""

    def live(step):
        b = step % COPY_EPISODE + 1 <= 2 and (b_until is None or step < b_until)
        return np.tile([True, b], n_copies)

    return live


def test_no_padded_step_reaches_the_gradient_estimate():
    env = ParameterSharingVecEnv(DyingAgents, n_envs=1)
    model = GPOMDP("MlpPolicy", env, n_episodes=4, baseline="none", seed=0)
    _, callback = model._setup_learn(10)
    calls = record_adds(model)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, 0)
    samples = model.rollout_buffer.result
    # 2 episodes of a (4 steps each) and 2 of b (2 steps each): b's 2 padded steps in between are no samples
    assert samples.n_samples == 12 and len(calls) == 8
    by_hand = rebuilt_by_hand(model, calls, live_by_hand(1, b_until=6))  # b is done after its 2nd episode
    assert by_hand.n_samples == 12
    g = model.gradient_estimate(samples)
    g_hand = model.gradient_estimate(by_hand)
    th.testing.assert_close(g, g_hand, rtol=1e-6, atol=1e-8)
    # the test can fail: with the padded steps kept, the estimate differs
    padded_in = rebuilt_by_hand(model, calls, lambda step: np.array([True, step < 6]))
    assert padded_in.n_samples == 14
    assert not th.allclose(model.gradient_estimate(padded_in), g_hand, rtol=1e-3)


def test_no_padded_step_reaches_trpos_batch():
    env = ParameterSharingVecEnv(DyingAgents, n_envs=2)
    model = TRPO("MlpPolicy", env, n_steps=10, seed=0)
    _, callback = model._setup_learn(100)
    calls = record_adds(model)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, 10)
    samples = model.rollout_buffer.result
    by_hand = rebuilt_by_hand(model, calls, live_by_hand(2))
    assert samples.n_samples == by_hand.n_samples == 2 * (10 + 6)  # per copy: a 10 steps, b 2 + 2 + 2 of them
    for field in ("observations", "actions", "old_log_prob", "returns", "advantages", "timesteps"):
        th.testing.assert_close(getattr(samples, field), getattr(by_hand, field))
    assert not (samples.observations == 0).all(dim=1).any()  # no zero (padding) observation was kept


def test_active_vec_monitor_logs_the_live_episodes_only():
    act = np.array([[0.5], [0.25]], dtype=np.float32)
    plain, active = (
        VecMonitor(ParameterSharingVecEnv(DyingAgents)),
        ActiveVecMonitor(ParameterSharingVecEnv(DyingAgents)),
    )
    for venv in (plain, active):
        venv.reset()
    episodes = {"plain": [], "active": []}
    for _ in range(2 * COPY_EPISODE):
        for name, venv in (("plain", plain), ("active", active)):
            _, _, _, infos = venv.step(act)
            episodes[name] += [(float(i["episode"]["r"]), int(i["episode"]["l"])) for i in infos if "episode" in i]
    # a: 4 steps of 0.5; b: 2 steps of 0.25; a plain VecMonitor adds b's padding as an episode of return 0
    assert sorted(episodes["active"]) == sorted([(2.0, 4), (0.5, 2)] * 2)
    assert (0.0, 2) in episodes["plain"] and len(episodes["plain"]) == 6


# ---------------------------------------------------------------------- the mean-embedding extractor
def extractor(local=2, feat=3, m=4):
    space = spaces.Box(-1, 1, (local + m * (feat + 1),), np.float32)
    th.manual_seed(0)
    return MeanEmbeddingExtractor(space, local, feat, m, embed_arch=(8, 5)), local, feat, m


def test_mean_embedding_is_the_masked_mean_of_the_encoded_neighbours():
    net, local, feat, m = extractor()
    rng = np.random.default_rng(0)
    x = th.as_tensor(rng.uniform(-1, 1, (6, local + m * (feat + 1))), dtype=th.float32)
    mask = th.tensor(
        [[1, 0, 1, 1], [0, 0, 0, 0], [1, 1, 1, 1], [0, 1, 0, 0], [1, 0, 0, 1], [0, 0, 1, 0]], dtype=th.float32
    )
    x[:, local + m * feat :] = mask
    out = net(x)
    assert out.shape == (6, local + 5)
    neighbours = x[:, local : local + m * feat].reshape(6, m, feat)
    for b in range(6):
        seen = [k for k in range(m) if mask[b, k] == 1]
        expected = th.stack([net.encoder(neighbours[b, k]) for k in seen]).mean(0) if seen else th.zeros(5)
        th.testing.assert_close(out[b, local:], expected)
        th.testing.assert_close(out[b, :local], x[b, :local])


def test_mean_embedding_ignores_order_and_unseen_neighbours():
    net, local, feat, m = extractor()
    rng = np.random.default_rng(1)
    x = th.as_tensor(rng.uniform(-1, 1, (3, local + m * (feat + 1))), dtype=th.float32)
    x[:, local + m * feat :] = th.tensor([1.0, 1.0, 0.0, 1.0])
    perm = [2, 0, 3, 1]
    y = x.clone()
    y[:, local : local + m * feat] = x[:, local : local + m * feat].reshape(3, m, feat)[:, perm].reshape(3, -1)
    y[:, local + m * feat :] = x[:, local + m * feat :][:, perm]
    th.testing.assert_close(net(x), net(y))
    z = x.clone()
    z[:, local + 2 * feat : local + 3 * feat] = 7.0  # the unseen neighbour's features
    th.testing.assert_close(net(x), net(z))


def test_mean_embedding_refuses_a_layout_that_does_not_fit():
    space = spaces.Box(-1, 1, (30,), np.float32)
    with pytest.raises(ValueError, match="embedding_layout"):
        MeanEmbeddingExtractor(space, local_dim=2, neighbour_dim=3, n_neighbours=4)
    with pytest.raises(ValueError, match="flat Box"):
        MeanEmbeddingExtractor(spaces.Discrete(3), local_dim=2, neighbour_dim=3, n_neighbours=4)


# ---------------------------------------------------------------------- episodic search on swarm copies
def rendezvous(**kw):
    return rendezvous_v0.parallel_env(n_agents=4, max_cycles=20, **kw)


def team_return_by_hand(model, make, seed):
    """The team return of the model's policy (its deterministic actions) in one episode, stepped by hand."""
    env = make()
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while env.agents:
        actions, _ = model.predict(np.stack([obs[a] for a in env.possible_agents]), deterministic=True)
        obs, rewards, *_ = env.step({a: actions[k] for k, a in enumerate(env.possible_agents)})
        total += float(np.mean(list(rewards.values())))
    return total


def test_a_candidate_is_a_swarm_copy_and_its_return_the_team_return():
    venv = ParameterSharingVecEnv(rendezvous, n_envs=3)
    model = CMAES("LinearPolicy", venv, population_size=5, n_episodes=1, common_random_numbers=False, seed=0)
    seeds = []
    reset_copy = venv.reset_copy
    venv.reset_copy = lambda copy, seed=None, options=None: seeds.append(seed) or reset_copy(copy, seed, options)
    thetas = model.search.ask()
    _, callback = model._setup_learn(1)
    model._make_batched()
    returns, _, _ = model._evaluate_population(thetas, callback)
    # 5 candidates on 3 copies: 2 rounds; only the playing copies stepped (5 episodes x 20 steps x 4 agents)
    assert model.num_timesteps == 5 * 20 * 4
    assert len(seeds) == 5 and len(set(seeds)) == 5  # one seeded reset per candidate (job j started j-th)
    for cand in (0, 3, 4):  # each candidate's return is the team return of its own copy, replayed by hand
        model.set_actor_vector(thetas[cand])
        assert returns[cand] == pytest.approx(team_return_by_hand(model, rendezvous, seeds[cand]), rel=1e-5)


def test_cmaes_gathers_a_swarm():
    make = lambda: rendezvous_v0.parallel_env(n_agents=6, max_cycles=40)  # noqa: E731
    model = CMAES("LinearPolicy", ParameterSharingVecEnv(make, n_envs=4), population_size=16, seed=0)
    before = np.mean([team_return_by_hand(model, make, 100 + s) for s in range(5)])
    model.learn(16 * 40 * 6 * 12)  # 12 generations
    after = np.mean([team_return_by_hand(model, make, 100 + s) for s in range(5)])
    # the agents start about half a world side apart (about -0.5 per step); gathering shrinks it
    assert after > before + 0.25 * abs(before), (before, after)


def test_episodic_search_refuses_contexts_and_transforming_wrappers_on_a_swarm():
    from stable_baselines3.common.vec_env import VecNormalize

    with pytest.raises(ValueError, match="VecMonitor"):
        CMAES("LinearPolicy", VecNormalize(ParameterSharingVecEnv(rendezvous)))
    model = CMAES("LinearPolicy", ActiveVecMonitor(ParameterSharingVecEnv(rendezvous, n_envs=2)), population_size=4)
    assert model._parallel_candidates() == 2


def test_a_crafted_mean_embedding_checkpoint_is_refused_before_it_is_built(tmp_path):
    import json
    import zipfile

    from sb3_policysearch.common.checkpoint import load_checkpoint
    from sb3_policysearch.common.safe_state import STATE_ENTRY
    from tests.helpers import rewrite

    make = lambda: rendezvous_v0.parallel_env(n_agents=4, max_cycles=20, observation="embedding")  # noqa: E731
    kwargs = {"features_extractor_class": MeanEmbeddingExtractor, "features_extractor_kwargs": make().embedding_layout}
    model = TRPO("MlpPolicy", ParameterSharingVecEnv(make), n_steps=16, policy_kwargs=kwargs, seed=0)
    model.save(tmp_path / "me.zip")
    loaded = TRPO.load(tmp_path / "me.zip")  # the round trip: the extractor is one of the package's classes
    obs = np.asarray(ParameterSharingVecEnv(make).reset())
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    with zipfile.ZipFile(tmp_path / "me.zip") as archive:
        document = json.loads(archive.read(STATE_ENTRY))
    extractor = document["attributes"]["policy_kwargs"]["features_extractor_kwargs"]
    extractor["embed_arch"] = [1] * 100_000  # a module per layer: refused before even a meta build
    rewrite(tmp_path / "me.zip", tmp_path / "layers.zip", {STATE_ENTRY: json.dumps(document).encode()})
    with pytest.raises(ValueError, match=r"declare 100\d+ layers"):
        load_checkpoint(tmp_path / "layers.zip")
    extractor["embed_arch"] = [64, 4096]  # wider than the weights: refused on the meta build, nothing allocated
    rewrite(tmp_path / "me.zip", tmp_path / "wide.zip", {STATE_ENTRY: json.dumps(document).encode()})
    with pytest.raises(ValueError, match="do not fit the model"):
        load_checkpoint(tmp_path / "wide.zip")


def test_our_algorithms_log_no_padding_episode_even_under_a_plain_vec_monitor():
    model = TRPO("MlpPolicy", VecMonitor(ParameterSharingVecEnv(DyingAgents, n_envs=2)), n_steps=8, seed=0)
    model.learn(16)
    lengths = sorted(int(e["l"]) for e in model.ep_info_buffer)
    # one rollout of 8 steps, per copy: a's 2 episodes of 4, b's 2 of 2, and no 2-step padding "episode"
    assert lengths == [2] * 4 + [4] * 4
    assert all(e["r"] != 0 for e in model.ep_info_buffer)


def test_copy_access_is_checked():
    venv = ParameterSharingVecEnv(rendezvous, n_envs=2)
    venv.reset()
    with pytest.raises(ValueError, match="no copy"):
        venv.reset_copy(-1)
    with pytest.raises(ValueError, match="distinct copies"):
        venv.step_copies(np.zeros((8, 2)), [0, 0])
    with pytest.raises(ValueError, match="one row per slot"):
        venv.step_copies(np.zeros((3, 2)), [0])


def test_a_mean_embedding_policy_gets_raw_observations_in_episodic_search():
    make = lambda: rendezvous_v0.parallel_env(n_agents=4, max_cycles=20, observation="embedding")  # noqa: E731
    kwargs = {"features_extractor_class": MeanEmbeddingExtractor, "features_extractor_kwargs": make().embedding_layout}
    model = CMAES("MlpPolicy", ParameterSharingVecEnv(make, n_envs=2), policy_kwargs=kwargs, seed=0)
    assert model.obs_normalizer is None  # the mask stays 0/1
    with pytest.raises(ValueError, match="0/1 mask"):
        CMAES("MlpPolicy", ParameterSharingVecEnv(make), policy_kwargs=kwargs, normalize_obs=True)
    with pytest.raises(ValueError, match="list or tuple of ints"):
        from collections import deque

        MeanEmbeddingExtractor(model.observation_space, embed_arch=deque([8]), **make().embedding_layout)


def test_contextual_search_is_refused_on_a_swarm_at_construction():
    from sb3_policysearch import REPS

    with pytest.raises(ValueError, match="contextual search is not supported"):
        REPS("LinearPolicy", ParameterSharingVecEnv(rendezvous), context=[0])


def test_sb3s_ppo_leaves_padded_steps_out_with_the_active_buffer(tmp_path):
    from stable_baselines3 import PPO

    from sb3_policysearch.multiagent import ActiveRolloutBuffer, PaddingMaskCallback

    env = ParameterSharingVecEnv(DyingAgents, n_envs=2)
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=5, n_epochs=1, rollout_buffer_class=ActiveRolloutBuffer, seed=0)
    seen = []
    original = model.rollout_buffer._get_samples

    def spy(batch_inds, env=None):
        seen.append(np.array(batch_inds))
        return original(batch_inds, env)

    model.rollout_buffer._get_samples = spy
    model.learn(32, callback=PaddingMaskCallback())
    rows = np.concatenate(seen)
    buffer = model.rollout_buffer
    # per copy: a's 8 steps and b's 4 live ones (b pads at each copy episode's steps 3 and 4)
    assert len(rows) == len(set(rows.tolist())) == 2 * (8 + 4)
    assert all(len(batch) <= 5 for batch in seen)
    flat_obs = buffer.observations.reshape(len(buffer.observations), -1)  # (flattened by get)
    assert not (flat_obs[rows] == 0).all(axis=1).any()  # no padding (zero) observation was trained on
    padded = np.setdiff1d(np.arange(len(flat_obs)), rows)
    assert len(padded) == 2 * 4 and (flat_obs[padded] == 0).all()
    # the buffer class survives the package's pickle-free load of SB3's zip
    from sb3_policysearch.common.checkpoint import load_checkpoint

    model.save(tmp_path / "ppo.zip")
    assert load_checkpoint(tmp_path / "ppo.zip", algo="ppo").rollout_buffer_class is ActiveRolloutBuffer
    # without the callback the buffer refuses to hand out unmarked rows
    fresh = PPO("MlpPolicy", env, n_steps=8, rollout_buffer_class=ActiveRolloutBuffer, seed=0)
    with pytest.raises(ValueError, match="PaddingMaskCallback"):
        fresh.learn(32)
