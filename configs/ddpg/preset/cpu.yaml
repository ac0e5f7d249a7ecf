# A CPU-sized state-based DDPG: the same algorithm and schedule as `paper` (n-step 3, one update every
# 2 steps after 4000 seed steps, noise 0.2 / clip 0.3, tau 0.01), with width 256 and batch 256 so
# that 100k frames fit in well under an hour of one core (docs/results.md has the measured figures).
ddpg: {hidden: 256}
train: {batch_size: 256}
