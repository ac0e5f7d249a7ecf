# A small model for CPUs, tests and the README demo. Same architecture, fewer units.
model:
  rssm: {deter: 64, hidden: 64, stoch: 8, classes: 8}
  encoder: {cnn_depth: 8, mlp_layers: 2, mlp_units: 64}
  decoder: {cnn_depth: 8, mlp_layers: 2, mlp_units: 64}
  head_layers: 2
  head_units: 64
method:
  disc_units: 64
  skill_units: 32
train:
  batch_size: 8
  batch_length: 16
