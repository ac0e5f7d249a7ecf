# A1-disabled (envs/a1.py): actions at 50 Hz (the issue), so action repeat 1; episodes of 1000 control
# steps (20 s, the length of Robot Parkour Learning's episodes); "run" is the default fine-tuning task
# (pre-training is reward-free on its own terrain: flat ground with random obstacles).
env:
  task: run
  episode_frames: 1000
  action_repeat: 1
# Falls terminate episodes (terminated, stored as is_terminal): a discount head learns them (DreamerV2 pred_discount)
model:
  discount_head: true
  grad_heads: [decoder, reward, discount]
