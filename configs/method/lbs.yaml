method: {name: lbs}
