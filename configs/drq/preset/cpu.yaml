# A CPU-sized DrQ: the same algorithm, views, schedule and 84x84x3-stack input as `paper`, with width 256
# and batch 64, so that a Lift learning check fits an hour of this 2-core CPU (docs/results.md).
ddpg: {hidden: 256}
drq: {feature_dim: 50}
train: {batch_size: 64}
