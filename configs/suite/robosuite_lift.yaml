# robosuite suites: robosuite's standard horizon of 500 control steps (20 Hz), action repeat 1
# (the paper's robosuite setting, Appendix table of robosuite hyper-parameters).
env:
  task: lift
  episode_frames: 500
  action_repeat: 1
