"""sarl: distraction-robust reinforcement learning from pixels (SAR and its baselines)."""

__version__ = "0.1.0"
