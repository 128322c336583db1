"""Parts shared by the centralized-critic algorithm family (buffer, env runner, perturbations)."""
