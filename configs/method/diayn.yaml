method: {name: diayn}
