"""Plain DreamerV2: no additions. Extrinsic reward only (phase=train, and the fine-tuning baseline)."""
from .base import Method


class Dreamer(Method):
    name = "dreamer"
    pretrains = False
