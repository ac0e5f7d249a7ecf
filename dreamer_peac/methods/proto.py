"""ProtoRL (Yarats et al. 2021, "Reinforcement Learning with Prototypical Representations") on the
state-based DDPG backbone, as CEURL DMC_state agent/proto.py (configs/agent/proto.yaml:22-28;
state-ddpg-facts.md section 5). The encoder is the identity on states, so its target copy has no weights.

Shapes: B batch, D state dims, P = method.proto_pred_dim (128), K = method.proto_num (512) prototypes,
Q = method.proto_queue (2048).

    predictor  p(o) = Linear(D -> P); its target p' a Polyak copy (rate method.proto_target_tau, 0.05)
    projector  Linear(P -> proto_proj_dim) ReLU Linear(-> P)
    prototypes C: Linear(P -> K, no bias); its rows are renormalised to unit length before the loss and
               before the reward (proto.py:93-96, 124-125, 99); all orthogonal-initialised (proto.py:57-67)
    loss       s = norm(proj(p(o_t))), t = norm(p'(o_{t+3})) (no grad),
               q = Sinkhorn-Knopp(C t / tau, 3 iterations) (B,K), tau = method.proto_tau (0.1);
               L = -mean_b sum_k q_bk log softmax_k(C s / tau)_bk; one Adam on p, proj, C (proto.py:74-77,121-151)
    reward     on o_{t+3}, after that step (proto.py:98-119,168-172): z = norm(p(o_{t+3})) (B,P);
               for each prototype k one batch row is drawn with probability softmax_b(C z)_kb and pushed
               into a FIFO queue of Q rows that starts at zeros (K rows per update); r_b = the L2 distance
               of z_b to its method.proto_topk-th (3rd) nearest queue row
    targets    p' <- (1 - 0.05) p' + 0.05 p once per update, after the actor step in the official
               (proto.py:200-203); here right after the reward, which gives the same numbers (p does not
               change in between and p' is used only by the next update's loss)
Hand-over (proto.py:83-91): the actor, p, proj, C and, with ddpg.init_critic, the WHOLE critic (Q heads
included) are copied; the critic target, p' and the queue stay fresh. Fine-tuning is DDPG on the extrinsic
reward; p, proj and C are not trained there, and p' keeps moving towards p as in the official update.
The queue and its pointer are buffers, so a checkpoint resumes them exactly. DDPG backbone only.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .explore_state import ExplorationState
from .urlb import orthogonal_init, relu_mlp

Tensor = torch.Tensor


def sinkhorn_knopp(scores: Tensor, iters: int = 3) -> Tensor:
    """Balanced soft assignments of B rows to K prototypes from scores (B,K) -> (B,K), each row summing
    to 1: Q = exp(scores - max) (K,B) / sum, then `iters` times rows to 1/K and columns to 1/B, then
    every column (sample) normalised to 1 (proto.py:15-28)."""
    q = (scores - scores.max()).exp().T                                   # (K,B)
    q = q / q.sum()
    K, B = q.shape
    for _ in range(iters):
        q = q * ((1.0 / K) / q.sum(1))[:, None]
        q = q * ((1.0 / B) / q.sum(0))[None, :]
    return (q / q.sum(0, keepdim=True)).T


def queue_distances(z: Tensor, queue: Tensor, k: int, chunk: int = 64) -> Tensor:
    """(B,P) points, (Q,P) queue -> (B,k) their k smallest L2 distances to the queue rows, ascending, as the
    norm of the coordinate differences (proto.py:115-116), `chunk` points at a time (memory chunk x Q x P,
    not B x Q x P); a point's distances do not depend on `chunk`."""
    if k > queue.shape[0]:
        raise ValueError(f"k={k} exceeds the queue's {queue.shape[0]} rows")
    out = [(z[i:i + chunk, None, :] - queue[None]).norm(dim=-1).topk(k, dim=1, largest=False, sorted=True).values
           for i in range(0, z.shape[0], chunk)]
    return torch.cat(out, 0)


class ProtoState(ExplorationState):
    name = "proto"
    paper_name = "ProtoRL"
    reference = "Yarats et al. 2021, Reinforcement Learning with Prototypical Representations"
    summary = "k-NN distance to a queue of prototype candidates (Sinkhorn prototypes)"

    def __init__(self, cfg, obs_dim, act_dim, num_embodiments):
        super().__init__(cfg, obs_dim, act_dim, num_embodiments)
        mc = cfg.method
        if mc.proto_queue % mc.proto_num:
            raise ValueError(f"method.proto_queue={mc.proto_queue} must be a multiple of method.proto_num="
                             f"{mc.proto_num} (each update enqueues proto_num candidates)")
        if mc.proto_topk > mc.proto_queue:
            raise ValueError(f"method.proto_topk={mc.proto_topk} exceeds method.proto_queue={mc.proto_queue}")
        P = mc.proto_pred_dim
        self.predictor = orthogonal_init(nn.Linear(obs_dim, P))
        self.predictor_target = orthogonal_init(nn.Linear(obs_dim, P)).requires_grad_(False)
        self.predictor_target.load_state_dict(self.predictor.state_dict())     # a deepcopy (proto.py:59)
        self.projector = orthogonal_init(relu_mlp(P, P, mc.proto_proj_dim, 1))
        self.protos = orthogonal_init(nn.Linear(P, mc.proto_num, bias=False))
        self.register_buffer("queue", torch.zeros(mc.proto_queue, P))
        self.register_buffer("queue_ptr", torch.zeros((), dtype=torch.long))

    def groups(self):
        return {"proto": (["predictor", "projector", "protos"], self.lr())}

    def transfer_modules(self):
        names = ["actor", "method.predictor", "method.projector", "method.protos"]
        return names + (["critic"] if self.cfg.ddpg.init_critic else [])

    @torch.no_grad()
    def normalise_protos(self) -> None:
        w = self.protos.weight
        w.copy_(F.normalize(w, dim=1, p=2))

    @torch.no_grad()
    def polyak_target(self) -> None:
        """p' <- tau * p + (1 - tau) * p' (utils.py:44-47 soft_update_params, evaluated in that form)."""
        tau = self.cfg.method.proto_target_tau
        for t, p in zip(self.predictor_target.parameters(), self.predictor.parameters()):
            t.copy_(tau * p + (1 - tau) * t)

    def prepare_update(self, batch, agent):
        if not self.trains_now:          # fine-tuning: only the target's Polyak step runs (module doc)
            self.polyak_target()

    def losses(self, batch):
        tau = self.cfg.method.proto_tau
        self.normalise_protos()
        s = F.normalize(self.projector(self.predictor(batch["obs"])), dim=1, p=2)           # (B,P)
        log_p = F.log_softmax(self.protos(s).float() / tau, dim=1)                          # (B,K)
        with torch.no_grad():
            t = F.normalize(self.predictor_target(batch["next_obs"]), dim=1, p=2)
            q = sinkhorn_knopp(self.protos(t).float() / tau)                                # (B,K)
        loss = -(q * log_p).sum(1).mean()
        return {"proto": loss}, {}, None

    def draw_candidates(self, prob: Tensor) -> Tensor:
        """One batch row per prototype: prob (K,B), rows summing to 1 -> (K,) long."""
        return torch.multinomial(prob, 1, replacement=True).squeeze(1)

    @torch.no_grad()
    def intrinsic_reward(self, batch):
        self.normalise_protos()
        z = F.normalize(self.predictor(batch["next_obs"]), dim=1, p=2)                      # (B,P)
        prob = F.softmax(self.protos(z).float().T, dim=1)                                   # (K,B)
        cand = self.draw_candidates(prob)
        Q = self.queue.shape[0]
        slots = (self.queue_ptr + torch.arange(cand.shape[0], device=z.device)) % Q            # (K,)
        self.queue.index_copy_(0, slots, z[cand])
        self.queue_ptr.add_(cand.shape[0]).remainder_(Q)
        dist = queue_distances(z, self.queue, self.cfg.method.proto_topk)                  # (B,k) ascending
        self.polyak_target()
        return dist[:, -1], {}
