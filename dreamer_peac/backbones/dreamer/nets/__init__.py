"""Pure-torch building blocks of the world model and the actor-critic (no env, no I/O)."""
from .compiled import region
from .decoder import ConvDecoder, MLPDecoder
from .dists import ClampedNormal, TruncNormal, categorical_kl, kl_balanced, onehot_st_sample, unit_normal_nll
from .encoder import ConvEncoder, MLPEncoder, preprocess_image
from .heads import Actor, Discriminator, ScalarHead, fp32_linear, mlp
from .rssm import RSSM, LayerNormGRUCell
from .streamnorm import StreamNorm
