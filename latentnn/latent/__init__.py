"""Latent dynamics model (E2C-style), its training, the ADM metric and the demo index."""

from latentnn.latent.metric import DemoIndex, distance
from latentnn.latent.model import LatentModel
from latentnn.latent.trainer import STOP_REASONS, ModelTrainer

__all__ = ["STOP_REASONS", "DemoIndex", "LatentModel", "ModelTrainer", "distance"]
