"""Controllers acting on nmpc_gym observations (filled in by the agents issue)."""
