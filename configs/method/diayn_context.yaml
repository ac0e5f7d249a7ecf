# Entropy 0.1 as PEAC-DIAYN and DIAYN (CEURL configs/agent/peac_diayn.yaml:16, diayn_dreamer.yaml:15)
method: {name: diayn_context, actor_ent: 0.1}
