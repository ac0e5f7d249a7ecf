# Official pre-training entropy 0.1 (CEURL configs/agent/diayn_dreamer.yaml:15 skill_actor_ent)
method: {name: diayn, actor_ent: 0.1}
