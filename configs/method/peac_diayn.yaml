method: {name: peac_diayn, actor_ent: 0.1}
# PEAC-DIAYN uses entropy scale 0.1 (official default)
