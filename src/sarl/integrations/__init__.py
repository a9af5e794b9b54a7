"""SAR inside other RL libraries: Stable-Baselines3 (:mod:`sarl.integrations.sb3`) and TorchRL
(:mod:`sarl.integrations.torchrl`). Each module imports its library when it is imported itself;
nothing here is imported by ``import sarl``. docs/own_agent.md shows both."""
