# Official pre-training actor entropy 0 (CEURL configs/agent/lbs_dreamer.yaml:9); fine-tuning uses model.actor_ent
method: {name: lbs, actor_ent: 0.0}
