"""Z layer, learned side: TinyGedanken, GedankenNet and baselines; files; training."""
from holopose.models.registry import ARCHITECTURES, ZModel, build_network, standardise_crops
from holopose.models.store import load_model, save_model, shipped_models

__all__ = ["ARCHITECTURES", "ZModel", "build_network", "standardise_crops", "load_model",
           "save_model", "shipped_models"]
