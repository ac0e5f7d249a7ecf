# Test-sized DrQ (tests/): 32x32 frames, width 32, 8 conv channels, batch 8; not for results.
ddpg: {hidden: 32, context_hidden: 16}
drq: {feature_dim: 16, conv_channels: 8}
env: {image_size: 32}
train: {batch_size: 8, seed_frames: 64, random_frames: 32, replay_capacity: 20000}
