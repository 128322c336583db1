"""rma3c-ray: robust multi-agent RL under adversarial state perturbations (RMA3C) on Ray RLlib."""

__version__ = "0.1.0"
