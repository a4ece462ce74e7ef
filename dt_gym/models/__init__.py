"""Models: observation encoders, the trajectory-guided flow-matching policy, trajectory world models and the
analytical FK baseline. Heavy submodules are imported on use, not here."""
