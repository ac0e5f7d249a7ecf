"""SMM (Lee et al. 2019, "Efficient Exploration via State Marginal Matching") on the state-based DDPG
backbone, as CEURL DMC_state agent/smm.py codes it (URLB's SMM; configs/ddpg/method/smm.yaml). DDPG only.

    z          one-hot over K = 4 (method.num_skills), drawn at every episode start and kept for the episode,
               in pre-training and fine-tuning alike: the official update_meta only switches z on a time
               step with is_last, which its loops never pass (they reset first), and its fine-tuning skill
               search sits behind the inverted `reward_free` flag and never runs (smm.py:171-212). One z
               per evaluation call. Actor and critic see cat(s, z).
    VAE        on x = cat(s, z), s = o_t: encoder (D+K) -> 150 -> 150 (ReLU), heads mu, logvar (128);
               decoder 128 -> 150 -> 150 -> D+K (ReLU); code = mu + exp(logvar / 2) * eps, eps ~ N(0, I)
               (smm.py:27-70). Loss = beta * mean KL(N(mu, sigma) || N(0, I)) + mean (x - dec(code))^2,
               beta 0.5; its own Adam at lr 1e-2 (method.smm_vae_beta, smm_vae_lr).
    predictor  q(z | s): D -> W -> W -> K (ReLU, W = ddpg.hidden) on o_t, per-sample CE; its own Adam at
               lr 1e-3 (method.smm_pred_lr) (smm.py:94-116, 229-240).
    reward     from the forward passes BEFORE the two steps (smm.py:257-268), per sample:
                   r = state_ent * h(s|z) + latent_ent * log K + latent_cond_ent * CE(q(. | s), z)
               h(s|z) = sum over the D+K dims of the squared reconstruction error; all coefficients 1.
               The +CE rewards the predictor's ERROR, the sign URLB's code has; the SMM paper's reward has
               +log q(z | s), i.e. method.smm_latent_cond_ent=-1.
    Every Linear is orthogonal with zero bias. Fine-tuning: the extrinsic reward, no SMM update, the default
    hand-over (actor, critic trunk).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..backbones.ddpg.method import SkillState, one_hot_skills
from .urlb import orthogonal_init, relu_mlp

Tensor = torch.Tensor


class SMMVAE(nn.Module):
    """x (B, D+K) -> (reconstruction (B, D+K), mu (B,C), logvar (B,C)) for a given eps (B,C)."""

    def __init__(self, inp: int, code: int = 128, hidden: int = 150):
        super().__init__()
        self.enc = nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.enc_mu = nn.Linear(hidden, code)
        self.enc_logvar = nn.Linear(hidden, code)
        self.dec = relu_mlp(code, inp, hidden, 2)
        self.code_dim = code
        orthogonal_init(self)

    def forward(self, x: Tensor, eps: Tensor):
        h = self.enc(x)
        mu, logvar = self.enc_mu(h), self.enc_logvar(h)
        return self.dec(eps * (0.5 * logvar).exp() + mu), mu, logvar


def smm_vae_terms(x: Tensor, recon: Tensor, mu: Tensor, logvar: Tensor, beta: float):
    """-> (VAE loss, h(s|z) (B,) = the per-sample sum of squared reconstruction errors)."""
    kl = -0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(1).mean()
    err = F.mse_loss(recon, x, reduction="none")
    return beta * kl + err.mean(), err.sum(1)


def smm_reward(h_s_z: Tensor, h_z_s: Tensor, k: int, state_ent: float, latent_ent: float,
               latent_cond_ent: float) -> Tensor:
    """state_ent * h(s|z) + latent_ent * log K + latent_cond_ent * CE(z | s), per sample (smm.py:261-267)."""
    return state_ent * h_s_z + latent_ent * math.log(k) + latent_cond_ent * h_z_s


class SMMState(SkillState):
    """SMM on the DDPG backbone (module doc)."""

    name = "smm"
    paper_name = "SMM"
    group = "skill"
    summary = "state marginal matching: VAE density and z-predictor reward, one z per episode"
    reference = "Lee et al. 2019, Efficient Exploration via State Marginal Matching"
    pretrains = True

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        self.meta_dim = cfg.method.num_skills
        self.skill_every = 0                      # one z per episode (module doc)
        self.z_pred = orthogonal_init(relu_mlp(obs_dim, self.meta_dim, cfg.ddpg.hidden, 2))
        self.vae = SMMVAE(obs_dim + self.meta_dim)

    def draw_meta(self, n, device):
        return one_hot_skills(n, self.meta_dim, device)

    def groups(self):
        mc = self.cfg.method
        return {"vae": (["vae"], mc.smm_vae_lr), "pred": (["z_pred"], mc.smm_pred_lr)}

    def losses(self, batch):
        mc = self.cfg.method
        z = batch[self.meta_key].float()                                     # (B,K)
        x = torch.cat([batch["obs"], z], -1)                                 # (B,D+K)
        eps = torch.randn(x.shape[0], self.vae.code_dim, device=x.device)
        recon, mu, logvar = self.vae(x, eps)
        vae_loss, h_s_z = smm_vae_terms(x, recon, mu, logvar, mc.smm_vae_beta)
        h_z_s = F.cross_entropy(self.z_pred(batch["obs"]), z.argmax(-1), reduction="none")   # (B,)
        reward = smm_reward(h_s_z.detach(), h_z_s.detach(), self.meta_dim, mc.smm_state_ent,
                            mc.smm_latent_ent, mc.smm_latent_cond_ent)
        metrics = {"smm_h_s_z": h_s_z.detach().mean(), "smm_h_z_s": h_z_s.detach().mean(),
                   "r_smm": reward.mean()}
        return {"vae": vae_loss, "pred": h_z_s.mean()}, metrics, reward
