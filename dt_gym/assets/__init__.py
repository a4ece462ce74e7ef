"""Package data: robot URDFs and the shipped default checkpoints."""
