# A CPU-sized DrQ: the same algorithm, views, update schedule and 84x84 3-frame input as `paper`, with
# width 256 and batch 32, so that the learning checks fit about an hour of one core of a 2-core CPU
# (an update costs about 0.45 s there; docs/results.md has the measured figures).
ddpg: {hidden: 256}
drq: {feature_dim: 50}
train: {batch_size: 32}
