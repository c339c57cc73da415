"""Indoor layouts as data: the model, procedural families, importers and ground truth."""
