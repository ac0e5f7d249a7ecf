# A CPU-sized model for learning from 64x64 pixels in about 90 minutes on 2 shared cores
# (benchmarks/learning.py). Same architecture as `paper`; between `small` and `paper` in every size.
#
# Why these sizes (speed probe, 2026-12-16, 2-core Xeon with AMX/AVX512-BF16, torch 2.13.0+cpu,
# bf16 autocast (precision=auto), batch 16x50, method dreamer, one torch thread, the machine shared
# with other jobs (load 2.5-7), so process CPU ms per full update is the comparable figure):
#   small  (deter 64,  stoch 8x8,   cnn 8,  heads 2x64)   0.41M params   ~1000 CPU ms / update
#   cpu    (deter 128, stoch 16x16, cnn 12, heads 2x128)  1.29M params   ~1140 CPU ms / update  <- this
#   cnn 16, deter 128, stoch 16x16, heads 2x128          1.82M params   ~1350 CPU ms / update
#   cnn 16, deter 200, stoch 32x16, heads 2x200          2.90M params   ~1450 CPU ms / update
#   paper  (deter 200, stoch 32x32, cnn 48, heads 4x400)  far slower (2 s+ at 2 threads uncontended)
# Most of an update's time at these sizes is fixed overhead (the 15-step imagination of 800 starts,
# per-op dispatch), so this size costs ~15% more than `small` for 3x the parameters and a 4x
# larger latent. With two torch threads on the loaded machine an update took 20x longer (threads
# waiting on each other behind other jobs), so the learning studies use train.threads=1.
# Collection from pixels, same machine: one agent step (2 control steps + a software-rendered EGL frame)
# 25.7 CPU ms with the model's shadow map, 16.9 ms with env.shadowsize=512, plus 1.9 ms acting at this
# size (bf16; 1.3 ms fp32): about 100 frames/s per core with no updates.
# The stand studies (benchmarks/learning.py STAND_SCHEDULE) train batch 8x50 every 15 frames: 100k frames =
# ~6400 updates x ~0.57 s = ~61 CPU minutes of updates plus ~25 of env and evaluation; on the shared
# machine (load 2.5-4.5) dreamer_walker_stand took 124 min wall (docs/results.md). peac_disc_pixels
# keeps 16x50 every 30 frames (30k frames, 34 min).
model:
  rssm: {deter: 128, hidden: 128, stoch: 16, classes: 16}
  encoder: {cnn_depth: 12, mlp_layers: 2, mlp_units: 128}
  decoder: {cnn_depth: 12, mlp_layers: 2, mlp_units: 128}
  head_layers: 2
  head_units: 128
method:
  disc_units: 128
  skill_units: 50
train:
  batch_size: 16
  batch_length: 50
