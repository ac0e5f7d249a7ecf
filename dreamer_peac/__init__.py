"""dreamer-peac: cross-embodiment unsupervised RL (PEAC) on a DreamerV2 world model."""
import os as _os

# OpenMP threads that spin while waiting (the default) stall badly when the cores are shared, with
# the renderer's threads, the replay prefetch thread or other processes: a small-model update went
# from 0.2 s to 2-3 s on a busy 2-core machine. Passive waiting avoids that. It must be set before
# torch is first imported, so it is set here; a value the user set is kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
