"""Typed configuration: dataclasses, YAML presets and dotted command-line overrides.

Defaults are the paper's values (PEAC, NeurIPS 2024, Appendix E; DreamerV2 as in the official code).
A config is built by layering, in this order:

    defaults (these dataclasses)
    -> configs/base.yaml-style preset files named by `preset=...` (model size) and `method=...`
    -> `key=value` overrides from the command line (dotted: `model.rssm.deter=200`)

OmegaConf structured configs validate every layer: an unknown key or a value of the wrong type
raises `ConfigError` naming the key.
"""
from __future__ import annotations

import dataclasses
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, List, Optional, Sequence, Tuple

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from . import allocator, precision
from .backbones import registry
from .backbones.ppo.config import PPOConfig

def _config_dir() -> Path:
    """The YAML presets: `dreamer_peac/configs/` in an installed wheel (setup.py maps the repository's
    configs/ there), else `configs/` at the repository root (a checkout or an editable install)."""
    here = Path(__file__).resolve().parent
    for path in (here / "configs", here.parent / "configs"):
        if (path / "preset").is_dir():
            return path
    return here / "configs"  # missing: preset_path names it


CONFIG_DIR = _config_dir()


class ConfigError(ValueError):
    """A bad key or value in a config file or an override."""


# ----------------------------------------------------------------------------------------------
# Model
# ----------------------------------------------------------------------------------------------
@dataclass
class RSSMConfig:
    deter: int = 200          # GRU units
    hidden: int = 200         # units of the input layer and of the prior/posterior MLPs
    stoch: int = 32           # number of categorical latents
    classes: int = 32         # classes per latent (stoch * classes = 1024 one-hot dims)


@dataclass
class EncoderConfig:
    cnn_depth: int = 48       # channels 48/96/192/384 (depth * 2**i)
    cnn_kernel: int = 4
    mlp_layers: int = 4       # state-vector encoder (model.obs=state)
    mlp_units: int = 400


@dataclass
class DecoderConfig:
    cnn_depth: int = 48
    cnn_kernels: List[int] = field(default_factory=lambda: [5, 5, 6, 6])
    out_act: str = "elu"      # after the last transposed conv: "elu" (official: its Decoder appends the
                              # activation to the last layer too, CEURL dreamer_utils.py:451-456) or "linear"
    mlp_layers: int = 4       # state-vector decoder
    mlp_units: int = 400


@dataclass
class ModelConfig:
    obs: str = "pixels"              # "pixels" (64x64x3 frames) or "state" (proprioceptive vector)
    rssm: RSSMConfig = field(default_factory=RSSMConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    head_layers: int = 4             # reward / critic / actor / LBS heads: 4 x 400 ELU
    head_units: int = 400
    # world-model loss
    kl_balance: float = 0.8
    kl_free: float = 1.0
    kl_scale: float = 1.0
    image_scale: float = 1.0
    reward_scale: float = 1.0
    discount_head: bool = False
    discount: float = 0.99
    # heads whose loss sends gradients into the world model; methods may change this
    grad_heads: List[str] = field(default_factory=lambda: ["decoder", "reward"])
    # optimisers (Adam)
    wm_lr: float = 3e-4
    actor_lr: float = 8e-5
    critic_lr: float = 8e-5
    opt_eps: float = 1e-5
    grad_clip: float = 100.0
    weight_decay: float = 1e-6       # decoupled and multiplicative: p <- (1 - wd) * p on every parameter
                                     # before each optimiser step (CEURL dreamer_utils.py:674-690)
    # behaviour in imagination
    horizon: int = 15
    lam: float = 0.95
    slow_critic_every: int = 100     # hard copy every N updates
    actor_ent: float = 1e-4
    actor_grad: str = "dynamics"     # "dynamics" or "reinforce"
    actor_min_std: float = 0.1
    actor_init_std: float = 2.0      # std = init_std * sigmoid(x / 2) + min_std
    actor_dist: str = "clamped_normal"  # official: Normal with clamped straight-through samples, plain
                                     # Normal log-prob/entropy (mastering-urlb utils.py:128); or "trunc_normal"
    critic_target_entropy: bool = True  # official side effect: its actor loss adds the entropy bonus in
                                     # place to a view of the lambda-returns (`objective = target[1:];
                                     # objective += ent_scale * ent`, CEURL dreamer.py:466), so the critic
                                     # regresses on R_t + actor_ent * H_t for t >= 1 (dynamics backprop only).
                                     # false: on R_t, as DreamerV2
    return_norm: bool = False        # normalise returns by a running mean |r|
    return_norm_momentum: float = 0.95


# ----------------------------------------------------------------------------------------------
# Methods (one registry in dreamer_peac/methods)
# ----------------------------------------------------------------------------------------------
@dataclass
class MethodConfig:
    name: str = "dreamer"            # dreamer | peac | lbs | peac_lbs | diayn | peac_diayn | lbs_context | diayn_context
    beta: float = 1.0                # weight of R_CE (the beta sweep is this one override)
    disc_units: int = 200            # PEAC discriminator MLP feature -> 200 -> 200 -> N
    disc_scale: float = 1.0          # weight of the discriminator CE in the world-model loss
    lbs_scale: float = 1.0
    num_skills: int = 50
    skill_every: int = 50            # agent steps between skill resamples
    skill_units: int = 50            # PEAC-DIAYN shared trunk feature -> 50 -> 50
    skill_lr: float = 3e-4
    diayn_scale: float = 1.0
    ce_scale: float = 1.0
    reward_norm: bool = True         # running mean |r| normalisation of the intrinsic reward
    reward_norm_momentum: float = 0.95
    actor_ent: Optional[float] = None  # method override of model.actor_ent (PEAC-DIAYN: 0.1)
    meta_ent: float = 1e-4           # meta-controller entropy (fine-tuning skill methods)
    finetune_actor_ent: Optional[float] = None  # entropy scale of the fine-tuned actor (a meta-controller's
                                     # skill executor included); None = the official value per method:
                                     # model.actor_ent (1e-4), except 0 for the skill executors of the
                                     # meta-controllers (no entropy term, peac_diayn.py:619-646,
                                     # skill_utils.py:268,294) and for APS / CIC (aps.py:62-67, cic.py:97-103)
    meta_lr: float = 8e-5
    r_ce_constant: bool = False      # True: R_CE = log p(e) - log q(e|.) as the paper writes it; the official
                                     # code drops the constant log p(e) = -log N (CEURL agent/peac.py)
    finetune_disc: str = "frozen"    # PEAC on DDPG / DrQ when fine-tuning: "frozen" (its fresh q(e | h) is not
                                     # trained: nothing reads it; the batches keep their history windows) |
                                     # "train" (the official: it keeps training, unused, CEURL peac.py:112-113)
    diayn_units: int = 0             # plain DIAYN discriminator width; 0 = the feature size (official:
                                     # hidden_dim = wm.inp_size, CEURL agent/diayn.py:46)
    diayn_finetune: str = "auto"     # plain DIAYN fine-tuning: "regress" (official regress_meta: one fixed
                                     # skill), "meta" (the meta-controller); auto = regress under
                                     # protocol.variant=official, meta under symmetric
    # state-based skill baselines (backbone=ddpg; configs/ddpg/method/<name>.yaml, CEURL DMC_state
    # configs/agent/<name>.yaml); the official quirks are the defaults, each fix an option
    aps_init_steps: int = 4096       # APS fine-tuning: least-squares task from this step on (num_init_steps)
    aps_copy_phi: bool = False       # APS hand-over: also copy phi (the official init_from leaves it fresh
                                     # and untrained, so its regression runs on random features: a bug)
    cic_knn_norm: str = "var"        # CIC's k-NN normaliser: "var" (official: the running variance,
                                     # cic.py:92-99) | "mean" (the PBE of APT / APS)
    smm_pred_lr: float = 1e-3        # SMM z-predictor Adam (smm.yaml sp_lr)
    smm_vae_lr: float = 1e-2         # SMM VAE Adam (smm.yaml vae_lr)
    smm_vae_beta: float = 0.5        # SMM VAE KL weight (smm.yaml vae_beta)
    smm_state_ent: float = 1.0       # SMM reward = state_ent * h(s|z) + latent_ent * log K
    smm_latent_ent: float = 1.0      #   + latent_cond_ent * CE(z | s) (smm.py:261-267); the official +CE
    smm_latent_cond_ent: float = 1.0  #   rewards the predictor's error; -1.0 gives the SMM paper's +log q(z|s)
    becl_updates: int = 3            # BeCL contrastive updates per agent update, each on its own batch
    becl_temp: float = 0.5           # BeCL InfoNCE temperature (becl.yaml temperature)
    becl_skill: int = -1             # BeCL fine-tuning skill index; -1: drawn once at construction (becl.py:47)
    # baselines (issue 11): ICM, RND, Plan2Explore, APT, APS, CIC, LSD (configs/method/<name>.yaml)
    baseline_units: int = 0          # hidden width of the baselines' networks; 0 = the official width (the
                                     # embedding size E for ICM/P2E/RND, the feature size F for APS/CIC/LSD)
    icm_scale: float = 1.0           # r = log(1 + icm_scale * ||forward error||) (icm_dreamer.yaml:10)
    rnd_scale: float = 1.0           # rnd_dreamer.yaml:11
    rnd_rep_dim: int = 512           # rnd_dreamer.yaml:12
    p2e_models: int = 5              # Plan2Explore ensemble size (plan2explore.py:13); also Disagreement's on
                                     # backbone=ddpg (DMC_state disagreement.py:12)
    # state-based exploration baselines (backbone=ddpg, CEURL DMC_state configs/agent/<name>.yaml): their
    # networks' width is ddpg.hidden; the official quirks are the defaults, each fix an option
    lbs_pred_pairwise: bool = True   # DDPG LBS / LBS-Context KL regressor, as coded: each prediction against
                                     # every KL of the batch, summed (a (B,1)-vs-(B,) broadcast, lbs.py:108);
                                     # false: each against its own KL
    proto_pred_dim: int = 128        # ProtoRL (proto.yaml:22-28): predictor output size
    proto_proj_dim: int = 512        #   projector hidden width
    proto_num: int = 512             #   number of prototypes
    proto_tau: float = 0.1           #   softmax temperature
    proto_topk: int = 3              #   reward = distance to the k-th nearest queue entry
    proto_queue: int = 2048          #   candidate queue size (a multiple of proto_num)
    proto_target_tau: float = 0.05   #   Polyak rate of the target predictor (encoder_target_tau)
    knn_k: int = 12                  # particle-entropy reward (APT, APS, CIC): k nearest neighbours
    knn_avg: bool = True             # mean over the k distances (else the k-th only)
    knn_rms: bool = False            # divide the distances by their running mean
    knn_clip: float = 0.0            # r <- max(r - clip, 0)
    knn_log: bool = True             # r <- log(1 + r)
    cic_temp: float = 0.5            # CIC contrastive temperature (cic_dreamer.yaml:29)
    lsd_scale: float = 1.0           # lsd.yaml:11
    choreo_code_dim: int = 16        # Choreographer code size (choreo.yaml code_dim)
    choreo_resample_every: int = 200  # updates between re-seeding unused codes; 0 = never (choreo.yaml)
    aps_lstsq_rows: int = 4096       # APS fine-tuning: the least-squares skill is solved once at least this
                                     # many replay rows are gathered, one update's batch after another, with
                                     # no behaviour update before (aps_dreamer.yaml lstsq_batch_size, aps.py:116-130);
                                     # 0 = from the first batch alone


# ----------------------------------------------------------------------------------------------
# Environment
# ----------------------------------------------------------------------------------------------
@dataclass
class EnvConfig:
    suite: str = "walker_mass"
    task: str = "stand"
    embodiments: str = "train"       # "train", "unseen", "all", or comma-separated ids "0,2,5"
    eval_embodiments: str = "all"
    image_size: int = 64
    action_repeat: int = 2
    episode_frames: int = 1000       # physics control steps per episode (500 agent steps)
    parallel: bool = False           # False: embodiments in-process, round-robin episodes;
                                     # True: one vector-env worker process per embodiment
    shadowsize: int = 0              # 0 keeps the model's own (paper look); 512 is a cheaper choice
    obs_state: bool = False          # also return the proprioceptive state vector
    osc_frame: str = "base"          # robosuite: the frame of the arms' OSC deltas, "base" (robosuite 1.5) or
                                     # "world" (robosuite 1.4, RL-ViGen; configs/drq/backbone.yaml)
    two_arm_layout: str = "parallel"  # robosuite TwoArmPegInHole: "parallel" or "opposed" (robosuite's
                                     # single-arm-opposed default, RL-ViGen; configs/drq/backbone.yaml)


# ----------------------------------------------------------------------------------------------
# Training schedule, run and logging
# ----------------------------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """The schedule (schedule.Cadence). Units: `frames`, `seed_frames`, `eval_every`, `snapshot_frames` and
    `log_every` count env frames (agent steps x action repeat) on every backbone. `random_frames` and
    `train_every` count frames on the Dreamer but AGENT STEPS on backbone=ddpg|drq, as the official
    num_expl_steps and update_every_steps do (RL-ViGen drq_config.yaml:46,48; CEURL configs/agent/ddpg.yaml:11),
    so that action repeat 2 keeps 2000 random steps and one update per 2 steps; their seed_frames is
    converted to seed_frames // action repeat steps, as utils.Until(num_seed_frames, action_repeat)."""
    frames: int = 2_000_010          # env frames (agent steps x action repeat)
    seed_frames: int = 4000          # frames before learning starts (no updates); ddpg|drq: the first update
                                     # at agent step seed_frames // action repeat (or the next multiple of
                                     # train_every)
    random_frames: int = 0           # the start of a run acting uniformly in [-1, 1] whatever seed_actions
                                     # says; frames on the Dreamer, agent steps on ddpg|drq (DrQ: 2000 steps,
                                     # RL-ViGen drq_config.yaml:48 num_expl_steps, drq.py:247-248); 0 = none
    seed_actions: str = "auto"       # actions during the seed frames: "random" (uniform in [-1, 1]) or
                                     # "policy"; auto = the agent's own policy outside pre-training (official
                                     # dreamer_finetune.py: agent.act throughout, the pre-trained agent when
                                     # fine-tuning, the fresh one in phase=train), random in pre-training
    train_every: int = 10            # between updates: frames on the Dreamer (10 = 5 agent steps at action
                                     # repeat 2), agent steps on ddpg|drq (update_every_steps 2)
    batch_size: int = 50
    batch_length: int = 50
    replay_capacity: int = 2_000_000  # steps (agent steps: frames / action repeat); the oldest episodes are evicted
    prefetch: int = 2
    eval_every: int = 10_000         # frames; 0 disables periodic evaluation. The run's end adds one only
                                     # where an episode or more followed the last (trainer.Run.final_eval_due):
                                     # fine-tuning's 100010 frames evaluate at 0 (eval_at_start), 10k, ..., 100k
    eval_at_start: bool = False      # also evaluate at frame 0, before any update (the zero-shot policy;
                                     # the official state-based finetune.py evaluates at steps 0, 10k, ...)
    eval_episodes: int = 5
    log_every: int = 5000
    checkpoint_minutes: float = 10.0
    snapshot_frames: List[int] = field(default_factory=lambda: [100_000, 500_000, 1_000_000, 2_000_000])
    device: str = "auto"             # auto | cpu | cuda
    precision: str = "auto"          # auto | fp32 | bf16 | fp16   (auto: bf16 on cuda if supported)
    compile: bool = False
    threads: int = 0                 # torch CPU threads; 0 keeps torch's default
    adam: str = "default"            # default | fused: the Adam kernel of every optimiser (precision.adam_choice;
                                     # fused is faster on the CPU and rounds otherwise, so it is an option)
    allocator: str = "tuned"         # tuned | system: glibc malloc keeps freed memory (mallopt M_MMAP_MAX=0,
                                     # M_TRIM_THRESHOLD, M_TOP_PAD=1G) instead of unmapping it, so an update
                                     # does not page-fault its activations in anew (dreamer_peac/allocator.py)
    async_collect: bool = False      # the vector-env workers step and render while the learner updates
                                     # (needs env.parallel=true); same update/frame ratio (dreamer_peac/driver.py)


@dataclass
class DDPGConfig:
    """The state-based DDPG backbone (backbone=ddpg). Defaults: CEURL DMC_state configs/agent/ddpg.yaml
    and pretrain.yaml (state-ddpg-facts.md section 1); the schedule lives in configs/ddpg/backbone.yaml."""
    hidden: int = 1024               # actor / critic trunk and hidden width (the state actor's feature_dim
                                     # is overridden by hidden_dim, ddpg.py:38)
    lr: float = 1e-4                 # Adam, actor and critic (ddpg.yaml:9)
    critic_tau: float = 0.01         # Polyak rate of the critic target (ddpg.yaml:10)
    stddev: float = 0.2              # constant exploration / smoothing std (ddpg.yaml:17)
    stddev_clip: float = 0.3         # clip of the target-policy and actor-loss noise (ddpg.yaml:18)
    nstep: int = 3                   # n-step returns (ddpg.yaml:20)
    discount: float = 0.99           # pretrain.yaml:13
    shards: int = 4                  # episodes split by index % shards, each batch from one shard in turn
                                     # (the official 4 replay loader workers, replay_buffer.py:140-142);
                                     # 1 = every batch mixes all episodes
    init_critic: bool = True         # fine-tuning copies the critic trunk (ddpg.yaml:21, ddpg.py:199-204)
    history: int = 10                # PEAC: (obs, action) pairs of history before o_t (peac.yaml his_o_a)
    context_hidden: int = 0          # PEAC GRU width; 0 = hidden (peac.py:12-31)
    skill_record: str = "official"   # the skill replay stores at o_t: "official" (the one before this step's
                                     # redraw, as the official pairs them, replay_buffer.py:162-166) |
                                     # "acted" (the one that chose a_t); see backbones/ddpg/method.py SkillState


@dataclass
class DrQConfig:
    """DrQ from pixels (backbone=drq; RL-ViGen algos/drq.py, cfgs/drq_config.yaml; robosuite-drq-facts.md
    section 1). The settings it shares with DDPG (width, lr, tau, n-step, discount, shards, PEAC history and
    GRU width, the critic hand-over) are the model-free family's `ddpg.*` keys; configs/drq/backbone.yaml
    sets them to the DrQ values."""
    feature_dim: int = 50            # the critic trunk's Linear -> LayerNorm -> tanh width (drq.py:163-164)
    frame_stack: int = 3             # frames concatenated along channels (drq_config.yaml:8)
    pad: int = 4                     # random-shift augmentation: replicate pad, then a random crop (drq.py:224)
    conv_channels: int = 32          # 4 conv layers 3x3, strides 2,1,1,1, no padding (drq.py:55-59)
    actor_layers: int = 2            # hidden layers of the actor MLP (hidden_depth, drq_config.yaml:55)
    critic_layers: int = 2           # hidden layers of each Q head (drq.py:166-174)
    init_temperature: float = 0.1    # alpha at the start (drq_config.yaml:53)
    log_std_min: float = -10.0       # log_std_bounds (drq_config.yaml:54)
    log_std_max: float = 2.0
    target_entropy: float = 0.0      # 0 = -|A| (drq.py:214)


@dataclass
class LoggerConfig:
    tensorboard: bool = True
    wandb: bool = False
    wandb_project: str = "dreamer-peac"
    progress: bool = True


@dataclass
class ProtocolConfig:
    # "official": every method fine-tunes as its official code does (dreamer_finetune.py: which heads shape
    #   the world model, reward normalisation, plain DIAYN's fixed regressed skill); "symmetric": every
    #   method fine-tunes the same way (grad heads model.grad_heads, no reward normalisation, the skill
    #   meta-controller for every skill method). README "Differences from the official code" lists both.
    #   The image baselines (ICM, RND, DIAYN, APS, CIC, LSD, Choreographer) run their official forms as
    #   released under "official", bugs included, since the paper's numbers came from them; "corrected":
    #   the official fine-tuning protocol with the corrected forms (each method's docstring lists them);
    #   "symmetric" also uses the corrected forms.
    variant: str = "official"


@dataclass
class Config:
    phase: str = "train"             # train (extrinsic reward) | pretrain (reward-free) | finetune
    backbone: str = registry.DEFAULT  # dreamer (DreamerV2 from pixels) | ddpg (state-based DDPG) | drq (DrQ
                                     # from stacked pixels, the paper's Robosuite backbone); see
                                     # dreamer_peac/backbones/registry.py
    preset: str = "paper"            # model size preset: paper | small
    run_dir: str = ""                # default: runs/<phase>-<method>-<suite>-<task>-s<seed>
    seed: int = 0
    snapshot: str = ""               # finetune: a pre-training snapshot to start from
    model: ModelConfig = field(default_factory=ModelConfig)
    method: MethodConfig = field(default_factory=MethodConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    drq: DrQConfig = field(default_factory=DrQConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)


# Keys that change the shape of a model or the meaning of the stored data. On resume they may not
# differ from the checkpoint's config.
SHAPE_KEYS = (
    "preset", "model.obs", "model.rssm", "model.encoder", "model.decoder", "model.head_layers",
    "model.head_units", "model.discount_head", "method.name", "method.num_skills", "method.disc_units",
    "method.skill_units", "method.diayn_units", "method.diayn_finetune", "protocol.variant",
    "method.baseline_units", "method.rnd_rep_dim", "method.p2e_models", "method.choreo_code_dim",
    "env.suite", "env.image_size", "env.obs_state", "env.osc_frame", "env.two_arm_layout", "phase", "backbone",
    "ddpg.hidden", "ddpg.history", "ddpg.context_hidden", "ddpg.nstep", "drq.feature_dim", "drq.frame_stack", "drq.conv_channels",
    "drq.actor_layers", "drq.critic_layers",
    "ppo.num_envs", "ppo.actor_hidden", "ppo.critic_hidden", "ppo.obs", "ppo.method_hidden", "ppo.peac_history",
    "ppo.peac_hidden", "ppo.steps_per_env", "ppo.terrain_levels", "ppo.terrain_tracks",
)


# ----------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------
def _wrap(fn, what: str):
    try:
        return fn()
    except OmegaConfBaseException as exc:  # names the key and the bad value
        raise ConfigError(f"{what}: {exc}") from None


def parse_overrides(args: Sequence[str]) -> List[str]:
    """Check that every override has the form key=value."""
    out = []
    for arg in args:
        if "=" not in arg or arg.startswith("="):
            raise ConfigError(f"override {arg!r} is not of the form key=value (e.g. model.rssm.deter=200)")
        out.append(arg)
    return out


def preset_path(kind: str, name: str) -> Path:
    path = CONFIG_DIR / kind / f"{name}.yaml"
    if not (CONFIG_DIR / kind).is_dir():
        raise ConfigError(f"no preset folder {CONFIG_DIR / kind}: this install has no configs/ (reinstall with "
                          f"`pip install .` from a checkout, which ships them)")
    if not path.exists():
        choices = sorted(p.stem for p in (CONFIG_DIR / kind).glob("*.yaml"))
        raise ConfigError(f"unknown {kind} preset {name!r}; choices: {choices}")
    return path


def load_config(overrides: Sequence[str] = (), base: Optional[Any] = None) -> Config:
    """Build a validated Config from defaults, presets and `key=value` overrides.

    The model-size preset (`preset=small`), the suite defaults (`env.suite=robosuite_lift`, where a
    file exists) and the method preset (`method=peac_lbs`, or `method.name=peac_lbs`) are YAML files under CONFIG_DIR (configs/); they are applied before the
    other overrides, so an explicit override always wins.
    """
    overrides = parse_overrides(overrides)
    schema = OmegaConf.structured(Config if base is None else base)
    cfg = schema
    kv = dict(o.split("=", 1) for o in overrides)
    preset = kv.pop("preset", None)
    method = kv.pop("method", None) or kv.get("method.name")
    backbone = kv.get("backbone") or (base.backbone if base is not None else registry.DEFAULT)
    if backbone not in registry.names():
        raise ConfigError(f"backbone={backbone!r} is not one of {list(registry.names())}")
    # a backbone with a config folder of its own (the registry's config_dir) keeps its presets under
    # configs/<config_dir>/: backbone.yaml (its schedule), preset/<name>.yaml (sizes), method/<name>.yaml
    # (a method's settings on that backbone); config_dir "" reads configs/preset and configs/method;
    # config_dir None: a backbone without presets (the dataclass defaults, the suite's and the overrides)
    folder = registry.get(backbone).config_dir
    sub = f"{folder}/" if folder else ""
    layers = []
    if sub and base is None:
        layers.append((sub.rstrip("/"), "backbone"))
    if folder is not None and (preset is not None or base is None):
        layers.append((sub + "preset", preset or "paper"))
    suite = kv.get("env.suite")
    if suite is not None and (CONFIG_DIR / "suite" / f"{suite}.yaml").exists():
        layers.append(("suite", suite))  # suite defaults (robosuite: its own horizon and action repeat)
    if method is not None:
        if folder == "" or (folder and (CONFIG_DIR / sub / "method" / f"{method}.yaml").exists()):
            layers.append((sub + "method", method))
        else:
            kv["method.name"] = method
    for kind, name in layers:
        path = preset_path(kind, name)
        data = _wrap(lambda: OmegaConf.load(path), f"preset file {path}")
        cfg = _wrap(lambda: OmegaConf.merge(cfg, data), f"preset file {path}")
    rest = [f"{k}={v}" for k, v in kv.items()]
    if preset is not None:
        rest.append(f"preset={preset}")
    cli = _wrap(lambda: OmegaConf.from_dotlist(rest), "command line")
    cfg = _wrap(lambda: OmegaConf.merge(cfg, cli), "override")
    obj = OmegaConf.to_object(cfg)
    validate(obj)
    return obj


def validate(cfg: Config) -> None:
    choices = {
        "phase": ("train", "pretrain", "finetune"),
        "model.obs": ("pixels", "state"),
        "model.actor_grad": ("dynamics", "reinforce"),
        "train.device": ("auto", "cpu", "cuda"),
        "train.precision": ("auto", "fp32", "bf16", "fp16"),
        "train.seed_actions": ("auto", "random", "policy"),
        "train.allocator": allocator.CHOICES,
        "train.adam": precision.ADAM_CHOICES,
        "method.finetune_disc": ("frozen", "train"),
        "model.actor_dist": ("clamped_normal", "trunc_normal"),
        "model.decoder.out_act": ("elu", "linear"),
        "method.diayn_finetune": ("auto", "regress", "meta"),
        "method.cic_knn_norm": ("var", "mean"),
        "ddpg.skill_record": ("official", "acted"),
        "protocol.variant": ("official", "symmetric", "corrected"),
        "backbone": registry.names(),
        "env.osc_frame": ("base", "world"),
        "env.two_arm_layout": ("parallel", "opposed"),
    }
    for key, allowed in choices.items():
        value = get_key(cfg, key)
        if value not in allowed:
            raise ConfigError(f"{key}={value!r} is not one of {list(allowed)}")
    positive = ("train.batch_size", "train.batch_length", "train.train_every", "env.image_size",
                "env.action_repeat", "model.horizon", "model.rssm.deter", "model.rssm.stoch")
    for key in positive:
        if get_key(cfg, key) <= 0:
            raise ConfigError(f"{key} must be > 0, got {get_key(cfg, key)}")
    bb = registry.get(cfg.backbone)   # what the backbone learns from and supports: the registry's row
    if cfg.model.obs not in bb.obs:
        raise ConfigError(f"backbone={cfg.backbone} learns from model.obs={'|'.join(bb.obs)}; "
                          f"got model.obs={cfg.model.obs!r}")
    problem = bb.check_config(cfg) if bb.check_config is not None else None
    if problem:
        raise ConfigError(problem)
    if cfg.train.compile and not bb.compiles:
        raise ConfigError(f"train.compile compiles the Dreamer's update; backbone={cfg.backbone} runs eager "
                          f"(drop train.compile=true)")
    if cfg.train.precision in ("bf16", "fp16") and not bb.reduced_precision:
        raise ConfigError(f"backbone={cfg.backbone} trains in fp32, as its official code; "
                          f"train.precision={cfg.train.precision} is not supported (use auto or fp32)")
    if get_key(cfg, "train.random_frames") < 0:
        raise ConfigError(f"train.random_frames must be >= 0, got {cfg.train.random_frames}")
    if cfg.phase == "finetune" and not cfg.snapshot:
        raise ConfigError("phase=finetune needs snapshot=PATH (a pre-training snapshot)")


def get_key(cfg: Any, dotted: str) -> Any:
    obj = cfg
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def to_yaml(cfg: Config) -> str:
    return OmegaConf.to_yaml(OmegaConf.structured(cfg))


def save_config(cfg: Config, path: Path) -> None:
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(to_yaml(cfg))
    tmp.replace(path)


def load_saved_config(path: Path) -> Config:
    """Read a resolved config saved in a run folder (validated against the schema)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"no config at {path}")
    data = _wrap(lambda: OmegaConf.load(path), f"config file {path}")
    # strict: a run folder's config.yaml is a file users edit, so an unknown key there is a typo to report
    cfg = _wrap(lambda: OmegaConf.merge(OmegaConf.structured(Config), data), f"config file {path}")
    return OmegaConf.to_object(cfg)


def diff_keys(old: Config, new: Config, prefix: str = "") -> List[str]:
    """Dotted keys whose values differ between two configs."""
    a, b = to_dict(old), to_dict(new)
    out: List[str] = []

    def rec(x, y, p):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                rec(x.get(k), y.get(k), f"{p}.{k}" if p else k)
        elif x != y:
            out.append(p)

    rec(a, b, prefix)
    return out


def is_shape_key(key: str) -> bool:
    return any(key == k or key.startswith(k + ".") for k in SHAPE_KEYS)


def shape_changes(old: Config, new: Config, skip: Sequence[str] = ()) -> List[str]:
    """'key: old -> new' for every key of SHAPE_KEYS whose value differs between two configs (resume
    refuses them; fine-tuning names them when a copied tensor does not fit), `skip` left out."""
    return [f"{k}: {get_key(old, k)!r} -> {get_key(new, k)!r}" for k in diff_keys(old, new)
            if is_shape_key(k) and k not in skip]


def drop_removed_keys(data: Any, schema: Any = Config, prefix: str = "") -> Tuple[Any, List[str]]:
    """A stored config (dict) without the keys this version's schema no longer has, and their dotted names.
    Configs stored inside checkpoints and snapshots may come from an older version; user input (and a
    run folder's editable config.yaml) never goes through here, so an unknown key typed by a user stays
    an error."""
    if not (isinstance(data, dict) and dataclasses.is_dataclass(schema)):
        return data, []
    fields = {f.name: f for f in dataclasses.fields(schema)}
    out, removed = {}, []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in fields:
            removed.append(name)
            continue
        sub = fields[key].type
        sub = getattr(sys.modules[__name__], sub, None) if isinstance(sub, str) else sub
        out[key], more = drop_removed_keys(value, sub, name + ".") if dataclasses.is_dataclass(sub) else (value, [])
        removed += more
    return out, removed


def _stored(data: Any, what: str) -> Config:
    data, removed = drop_removed_keys(data)
    if removed:
        warnings.warn(f"{what}: ignoring keys this version no longer has: {', '.join(removed)}", stacklevel=3)
    cfg = _wrap(lambda: OmegaConf.merge(OmegaConf.structured(Config), OmegaConf.create(data)), what)
    return OmegaConf.to_object(cfg)


def config_from_dict(data: dict) -> Config:
    """A Config from a plain dict (as stored in checkpoints and snapshots), validated; keys an older
    version had and this one no longer has are dropped with a warning."""
    return _stored(data, "stored config")
