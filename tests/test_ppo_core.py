"""The PPO backbone's core (dreamer_peac/backbones/ppo): GAE on a hand-computed case, time-out bootstrapping,
the minimum std, the adaptive learning-rate rule, the method hook's history, determinism and resume, the
config checks and configs/ppo/. Tiny sizes, CPU (one test on CUDA where a device is present)."""
from __future__ import annotations

import io
import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from dreamer_peac.backbones.ppo.algorithm import PPO, adaptive_lr, gaussian_kl
from dreamer_peac.backbones.ppo.checks import check_ppo
from dreamer_peac.backbones.ppo.config import PPOConfig
from dreamer_peac.backbones.ppo.hook import IntrinsicReward, RolloutView
from dreamer_peac.backbones.ppo.nets import ActorCritic
from dreamer_peac.backbones.ppo.storage import RolloutStorage

REPO = Path(__file__).resolve().parent.parent
TINY = PPOConfig(num_envs=8, steps_per_env=6, actor_hidden=[16, 16], critic_hidden=[16, 16])


def fill_hand_case(st: RolloutStorage, time_out_at_1: bool = False, successor_v1=None, gamma=0.5):
    """N=1, T=3: r = 1, 2, 3; V = 0.5, 1.0, 1.5; the episode ends after step 1."""
    for t, (r, v, d) in enumerate([(1.0, 0.5, 0), (2.0, 1.0, 1), (3.0, 1.5, 0)]):
        to = torch.tensor([bool(time_out_at_1 and t == 1)])
        sv = None if successor_v1 is None else torch.tensor([successor_v1 if t == 1 else 0.0])
        st.add(torch.zeros(1, 2), torch.zeros(1, 1), torch.tensor([r]), torch.tensor([d]), torch.tensor([v]),
               torch.zeros(1), torch.zeros(1, 1), torch.ones(1, 1), gamma, time_outs=to, successor_values=sv)


def normalised(a):
    a = torch.tensor(a, dtype=torch.float64)
    mean = sum(a.tolist()) / len(a)
    std = math.sqrt(sum((x - mean) ** 2 for x in a.tolist()) / (len(a) - 1))   # unbiased, as torch.std
    return [(x - mean) / (std + 1e-8) for x in a.tolist()]


# ------------------------------------------------------------------------------------------------ GAE
def test_gae_hand_computed():
    # gamma = lambda = 0.5, V(s_3) = 2:
    #   t=2: delta = 3 + 0.5*2 - 1.5 = 2.5                 A = 2.5
    #   t=1: done: delta = 2 - 1 = 1.0                     A = 1.0
    #   t=0: delta = 1 + 0.5*1.0 - 0.5 = 1.0               A = 1.0 + 0.5*0.5*1.0 = 1.25
    #   R = A + V = 1.75, 2.0, 4.0
    st = RolloutStorage(1, 3, 2, 1)
    fill_hand_case(st)
    st.compute_returns(torch.tensor([2.0]), gamma=0.5, lam=0.5)
    assert st.returns[:, 0].tolist() == pytest.approx([1.75, 2.0, 4.0], abs=1e-6)
    assert st.advantages[:, 0].tolist() == pytest.approx(normalised([1.25, 1.0, 2.5]), abs=1e-5)


def test_time_out_bootstrap_current_value():
    # step 1 ends by time-out: its reward gets + gamma V(s_1) = 2 + 0.5*1.0 = 2.5 (the fork: ppo.py:115-116)
    #   t=1: delta = 2.5 - 1 = 1.5, A = 1.5;  t=0: A = 1.0 + 0.25*1.5 = 1.375;  R = 1.875, 2.5, 4.0
    st = RolloutStorage(1, 3, 2, 1)
    fill_hand_case(st, time_out_at_1=True)
    assert st.bootstrap[:, 0].tolist() == pytest.approx([0.0, 0.5, 0.0])
    st.compute_returns(torch.tensor([2.0]), gamma=0.5, lam=0.5)
    assert st.returns[:, 0].tolist() == pytest.approx([1.875, 2.5, 4.0], abs=1e-6)


def test_time_out_bootstrap_successor_value():
    # with V(s_2^truncated) = 4 given: r_1 = 2 + 0.5*4 = 4, A_1 = 3, A_0 = 1 + 0.25*3 = 1.75
    st = RolloutStorage(1, 3, 2, 1)
    fill_hand_case(st, time_out_at_1=True, successor_v1=4.0)
    st.compute_returns(torch.tensor([2.0]), gamma=0.5, lam=0.5)
    assert st.returns[:, 0].tolist() == pytest.approx([2.25, 4.0, 4.0], abs=1e-6)


def test_ppo_record_successor_uses_critic_of_successor_obs():
    cfg = replace(TINY, num_envs=4, steps_per_env=4, mini_batches=2, timeout_bootstrap="successor")
    ac = ActorCritic.from_config(cfg, 3, 2)
    ppo = PPO(ac, cfg)
    obs, succ = torch.randn(4, 3), torch.randn(4, 3)
    to = torch.tensor([True, False, True, False])
    with pytest.raises(ValueError, match="successor_obs"):
        ppo.record(obs, ppo.act(obs), torch.zeros(4), to, time_outs=to)
    ppo.record(obs, ppo.act(obs), torch.zeros(4), to, time_outs=to, successor_obs=succ)
    with torch.no_grad():
        expect = cfg.gamma * ac.value(succ) * to.float()
    assert torch.allclose(ppo.storage.bootstrap[0], expect)


def test_intrinsic_reward_replaces_or_adds_and_keeps_bootstrap():
    st = RolloutStorage(1, 3, 2, 1)
    fill_hand_case(st, time_out_at_1=True)
    intr = torch.tensor([[10.0], [20.0], [30.0]])
    assert st.rewards_for_gae(intr, "replace", 0.5)[:, 0].tolist() == pytest.approx([5.0, 10.5, 15.0])
    assert st.rewards_for_gae(intr, "add", 1.0)[:, 0].tolist() == pytest.approx([11.0, 22.5, 33.0])
    assert st.rewards_for_gae()[:, 0].tolist() == pytest.approx([1.0, 2.5, 3.0])
    with pytest.raises(ValueError, match=r"\(T, N\)"):
        st.rewards_for_gae(torch.zeros(3))


# ------------------------------------------------------------------------------------------------ policy
def test_actor_critic_layout_and_initial_std():
    ac = ActorCritic(48, 12)
    lin = [m for m in ac.actor if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in lin] == [(48, 512), (512, 256), (256, 128), (128, 12)]
    assert isinstance(ac.actor[1], torch.nn.ELU) and isinstance(ac.actor[-1], torch.nn.Tanh)
    assert ac.critic[-1].out_features == 1 and not isinstance(ac.critic[-1], torch.nn.Tanh)
    assert torch.equal(ac.std.detach(), torch.ones(12))
    assert [n for n, _ in ac.named_parameters()][0] == "std"   # the fork's parameters() order


def rollout(ppo: PPO, seed: int, obs_dim: int):
    g = torch.Generator().manual_seed(seed)
    N, T = ppo.storage.num_envs, ppo.storage.steps
    obs = torch.randn(N, obs_dim, generator=g)
    for _ in range(T):
        out = ppo.act(obs)
        nxt = torch.randn(N, obs_dim, generator=g)
        done = torch.rand(N, generator=g) < 0.2
        ppo.record(obs, out, torch.randn(N, generator=g), done, time_outs=done & (torch.rand(N, generator=g) < 0.5),
                   next_obs=nxt, embodiment_id=torch.arange(N) % 3)
        obs = nxt
    return obs


def test_min_std_clamped_after_update():
    ac = ActorCritic.from_config(TINY, 5, 3)
    with torch.no_grad():
        ac.std.copy_(torch.tensor([0.05, 0.5, 1.0]))
    ppo = PPO(ac, TINY)
    ppo.compute_returns(rollout(ppo, 0, 5))
    trace = []
    ppo.update(trace=trace)
    std = ac.std.detach()
    assert std[0].item() == pytest.approx(TINY.min_std)           # clamped to the table's 0.2
    assert (std[1:] > TINY.min_std).all() and not torch.equal(std[1:], torch.tensor([0.5, 1.0]))  # stepped
    # the clamp is after the update, not at use: the mini-batches saw the std below 0.2 (entropy uses it)
    h0 = -trace[0]["entropy"].item()
    assert h0 < 3 * (0.5 + 0.5 * math.log(2 * math.pi)) + math.log(0.2 * 0.5 * 1.0)


# ------------------------------------------------------------------------------------------------ adaptive lr
def test_adaptive_lr_rule():
    assert adaptive_lr(1e-3, 0.03, 0.01) == pytest.approx(1e-3 / 1.5)     # KL > 2 desired: down
    assert adaptive_lr(1e-3, 0.004, 0.01) == pytest.approx(1.5e-3)        # KL < desired / 2: up
    assert adaptive_lr(1e-3, 0.01, 0.01) == 1e-3                          # in between: kept
    assert adaptive_lr(1e-3, 0.02, 0.01) == 1e-3                          # the bounds are strict
    assert adaptive_lr(1e-3, 0.005, 0.01) == 1e-3
    assert adaptive_lr(1e-3, 0.0, 0.01) == 1e-3                           # KL exactly 0: kept
    assert adaptive_lr(1.2e-5, 1.0, 0.01) == 1e-5                         # floor 1e-5
    assert adaptive_lr(9e-3, 1e-4, 0.01) == 1e-2                          # ceiling 1e-2


def test_adaptive_lr_in_update_applies_before_each_step():
    cfg = replace(TINY, lr=1e-3, schedule="adaptive")
    ac = ActorCritic.from_config(cfg, 5, 3)
    ppo = PPO(ac, cfg)
    ppo.compute_returns(rollout(ppo, 1, 5))
    trace = []
    ppo.update(trace=trace)
    lr = 1e-3
    for step in trace:
        lr = adaptive_lr(lr, float(step["kl"]), cfg.desired_kl)
        assert step["lr"] == pytest.approx(lr)
    assert len({s["lr"] for s in trace}) > 1      # the rule moved it in this update
    assert ppo.optimizer.param_groups[0]["lr"] == pytest.approx(lr) and ppo.learning_rate == pytest.approx(lr)
    fixed = PPO(ActorCritic.from_config(TINY, 5, 3), TINY)
    fixed.compute_returns(rollout(fixed, 1, 5))
    fixed_trace = []
    fixed.update(trace=fixed_trace)
    assert {s["lr"] for s in fixed_trace} == {1e-4}       # schedule=fixed: the table's lr throughout


def test_kl_is_the_gaussian_kl_up_to_the_forks_epsilon():
    g = torch.Generator().manual_seed(0)
    mu, old_mu = torch.randn(64, 4, generator=g), torch.randn(64, 4, generator=g)
    sigma, old_sigma = torch.rand(64, 4, generator=g) + 0.5, torch.rand(64, 4, generator=g) + 0.5
    ref = torch.distributions.kl_divergence(torch.distributions.Normal(old_mu, old_sigma),
                                            torch.distributions.Normal(mu, sigma)).sum(-1)
    assert torch.allclose(gaussian_kl(mu, sigma, old_mu, old_sigma), ref, atol=4 * 4e-5)


# ------------------------------------------------------------------------------------------------ determinism
def run_once(seed: int, perm_seed=None):
    torch.manual_seed(123)   # the same initial weights; the seeds below drive the rest
    ac = ActorCritic.from_config(TINY, 5, 3)
    ppo = PPO(ac, TINY, seed=seed)
    if perm_seed is not None:
        ppo.perm_generator.manual_seed(perm_seed)
    ppo.compute_returns(rollout(ppo, 7, 5))
    ppo.update()
    return ppo


def test_determinism_same_seed_same_update():
    torch.manual_seed(999)        # the global RNG is not read: a different state changes nothing
    a = run_once(3)
    torch.manual_seed(4242)
    torch.rand(17)
    b = run_once(3)
    for (n, p), q in zip(a.actor_critic.named_parameters(), b.actor_critic.parameters()):
        assert torch.equal(p, q), n
    c = run_once(3, perm_seed=11)   # another mini-batch order: another update
    assert not all(torch.equal(p, q) for p, q in zip(a.actor_critic.parameters(), c.actor_critic.parameters()))


def test_permutation_matches_torch_randperm_of_the_same_seed():
    ppo = PPO(ActorCritic.from_config(TINY, 5, 3), TINY, seed=5)
    torch.manual_seed(5)
    assert torch.equal(ppo.permutation(), torch.randperm(TINY.num_envs * TINY.steps_per_env))


def test_resume_from_state_dict_continues_identically():
    a = run_once(2)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)        # as a checkpoint goes to disk
    buf.seek(0)
    sd = torch.load(buf, weights_only=False)
    torch.manual_seed(0)
    b = PPO(ActorCritic.from_config(TINY, 5, 3), TINY, seed=99)
    b.load_state_dict(sd)
    for ppo in (a, b):
        ppo.compute_returns(rollout(ppo, 8, 5))
        ppo.update()
    for p, q in zip(a.actor_critic.parameters(), b.actor_critic.parameters()):
        assert torch.equal(p, q)
    assert a.storage.actions.equal(b.storage.actions)    # the same action noise after resume


# ------------------------------------------------------------------------------------------------ hook
def test_history_windows_across_episodes_and_rollouts():
    # N=1, S=1, A=1; obs_t = t, action_t = 10 t; the episode ends after step 2 (of rollout 0)
    st = RolloutStorage(1, 4, 1, 1, history=3)

    def fill(t0, done_at=()):
        for t in range(t0, t0 + 4):
            st.add(torch.tensor([[float(t)]]), torch.tensor([[10.0 * t]]), torch.zeros(1),
                   torch.tensor([t in done_at]), torch.zeros(1), torch.zeros(1), torch.zeros(1, 1),
                   torch.ones(1, 1), 0.99)

    fill(0, done_at=(2,))
    pairs, valid = st.history(3)
    assert pairs.shape == (4, 1, 3, 2) and valid.shape == (4, 1, 3)
    assert valid[:, 0].tolist() == [[False, False, False], [False, False, True], [False, True, True],
                                    [False, False, False]]          # s_3 starts a new episode
    assert pairs[2, 0].tolist() == [[0.0, 0.0], [0.0, 0.0], [1.0, 10.0]]
    st.clear()
    fill(4)
    pairs, valid = st.history(3)
    # s_4's history: the pairs of steps 1, 2, 3 of rollout 0; only step 3 is in its episode
    assert valid[0, 0].tolist() == [False, False, True] and pairs[0, 0, 2].tolist() == [3.0, 30.0]
    assert valid[3, 0].tolist() == [True, True, True]
    assert pairs[3, 0].tolist() == [[4.0, 40.0], [5.0, 50.0], [6.0, 60.0]]
    short, _ = st.history(2, envs=slice(0, 1))
    assert short[3, 0].tolist() == [[5.0, 50.0], [6.0, 60.0]]
    with pytest.raises(ValueError, match="exceeds"):
        st.history(4)


class CountingReward:
    """A method stand-in: reward = the number of valid history pairs (reads the view only)."""
    history = 2

    def reward(self, rollout: RolloutView) -> torch.Tensor:
        return rollout.history_valid.float().sum(-1)


def test_method_reward_enters_gae():
    cfg = replace(TINY, gamma=0.0, lam=0.0)    # gamma 0: returns are the rewards themselves
    ppo = PPO(ActorCritic.from_config(cfg, 5, 3), cfg, keep_next_obs=True, history=2)
    method = CountingReward()
    assert isinstance(method, IntrinsicReward)
    last = rollout(ppo, 3, 5)
    view = ppo.rollout_view(method.history)
    assert view.next_obs.shape == view.obs.shape and view.embodiment_id[0].tolist() == [0, 1, 2, 0, 1, 2, 0, 1]
    r = method.reward(view)
    ppo.compute_returns(last, intrinsic=r)
    assert torch.allclose(ppo.storage.returns, r)     # replace, scale 1, no time-out bootstrap at gamma 0
    assert ppo.update()["value_loss"] > 0


# ------------------------------------------------------------------------------------------------ config
def test_checks_refuse_bad_settings():
    assert check_ppo(PPOConfig()) is None
    msg = check_ppo(replace(PPOConfig(), num_envs=10, steps_per_env=3, mini_batches=4))
    assert msg and "do not divide" in msg and "\n" not in msg
    assert "ppo.schedule" in check_ppo(replace(PPOConfig(), schedule="cosine"))
    assert "ppo.lr" in check_ppo(replace(PPOConfig(), lr=0.0))
    assert "ppo.gamma" in check_ppo(replace(PPOConfig(), gamma=1.5))
    assert "ppo.actor_hidden" in check_ppo(replace(PPOConfig(), actor_hidden=[]))
    with pytest.raises(ValueError, match="do not divide"):
        PPO(ActorCritic(3, 2), replace(TINY, num_envs=5, steps_per_env=3))


def test_update_needs_a_full_rollout_with_returns():
    ppo = PPO(ActorCritic.from_config(TINY, 5, 3), TINY)
    with pytest.raises(RuntimeError, match="compute_returns"):
        ppo.update()
    last = rollout(ppo, 0, 5)
    with pytest.raises(RuntimeError, match="compute_returns"):
        ppo.update()                      # full, but no returns yet
    ppo.compute_returns(last)
    ppo.update()
    with pytest.raises(RuntimeError, match="compute_returns"):
        ppo.update()                      # the rollout was used: cleared


def test_paper_defaults():
    c = PPOConfig()
    assert (c.clip, c.lam, c.lr, c.gamma, c.min_std, c.num_envs, c.steps_per_env, c.epochs, c.mini_batches) == \
        (0.2, 0.95, 1e-4, 0.99, 0.2, 4096, 24, 5, 4)
    assert (c.schedule, c.value_coef, c.max_grad_norm, c.init_std, c.actor_hidden) == \
        ("fixed", 1.0, 1.0, 1.0, [512, 256, 128])


@pytest.mark.parametrize("preset", ["paper", "cpu", "tiny"])
def test_config_files_validate(preset):
    from dreamer_peac import config as C
    schema = {"ppo": C.__dict__.get("PPOConfig", PPOConfig), "env": C.EnvConfig, "model": C.ModelConfig,
              "train": C.TrainConfig}
    merged = {}
    for path in (REPO / "configs/ppo/backbone.yaml", REPO / f"configs/ppo/preset/{preset}.yaml"):
        data = OmegaConf.to_container(OmegaConf.load(path))
        assert set(data) <= set(schema), path
        for key, value in data.items():
            base = merged.get(key, OmegaConf.structured(schema[key]))
            merged[key] = OmegaConf.merge(base, value)       # an unknown key or a wrong type raises
    ppo = OmegaConf.to_object(merged["ppo"])
    assert check_ppo(ppo) is None
    assert merged["model"].obs == "state"
    assert ppo.lr == 1e-4 and ppo.schedule == "fixed" and ppo.min_std == 0.2


# ------------------------------------------------------------------------------------------------ CUDA
@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_update_matches_cpu():
    out = {}
    for dev in ("cpu", "cuda"):
        torch.manual_seed(0)
        ac = ActorCritic.from_config(TINY, 5, 3)
        ppo = PPO(ac, TINY, device=dev, seed=0)
        g = torch.Generator().manual_seed(1)
        N, T = TINY.num_envs, TINY.steps_per_env
        obs = torch.randn(T + 1, N, 5, generator=g)
        acts = torch.randn(T, N, 3, generator=g)
        for t in range(T):
            with torch.no_grad():
                o = obs[t].to(dev)
                dist = ac.distribution(o)
                a = acts[t].to(dev)
                step = {"action": a, "value": ac.value(o), "log_prob": dist.log_prob(a).sum(-1), "mu": dist.mean,
                        "sigma": dist.stddev}
            ppo.record(obs[t], step, torch.randn(N, generator=g), torch.rand(N, generator=g) < 0.2)
        ppo.compute_returns(obs[T])
        ppo.update(perm=torch.randperm(N * T, generator=torch.Generator().manual_seed(2)))
        out[dev] = [p.detach().cpu() for p in ac.parameters()]
    for p, q in zip(out["cpu"], out["cuda"]):
        assert torch.allclose(p, q, rtol=1e-4, atol=1e-5)
