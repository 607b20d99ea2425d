"""defonet: learn how bodies deform under load (Defo-Net), from an open FEM data engine to a
robot-facing predictor."""

__version__ = "0.1.0"
