method: {name: peac_lbs}
