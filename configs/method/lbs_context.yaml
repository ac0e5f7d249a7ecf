method: {name: lbs_context}
