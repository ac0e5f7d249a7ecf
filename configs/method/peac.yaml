method: {name: peac}
