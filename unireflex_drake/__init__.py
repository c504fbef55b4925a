"""UniReflex as a Drake block diagram: plug-and-play force control for frozen generative policies."""

__version__ = "0.1.0"
