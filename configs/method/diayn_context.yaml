method: {name: diayn_context}
