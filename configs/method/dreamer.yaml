method: {name: dreamer}
