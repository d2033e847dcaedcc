"""Underfitting or overfitting? A Z model's error on its own training bank against a held-out bank.

    .venv/bin/python benchmarks/z_fit_gap.py MODEL TRAIN.h5 VAL.h5 [--crops 1500] [--seed 0]

Draws the same number of random crops (the training sampler's draw) from each bank, predicts
them without the model's calibration (the network alone), and prints one JSON record with the
MAE, RMSE and max absolute error on each. Errors that are alike on both banks mean the network
has not yet fitted what it was shown (more or better training helps); a much smaller training
error means it memorises its bank (more data helps, e.g. ``--train simulate``).
"""
import argparse
import json

import numpy as np
import torch

import holopose as hp
from holopose.models.train import CropBank

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("train")
    ap.add_argument("val")
    ap.add_argument("--crops", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    model = hp.load_model(args.model)
    out = {"model": args.model, "crops": args.crops, "seed": args.seed,
           "threads": torch.get_num_threads(), "banks": {}}
    for role, path in (("train", args.train), ("val", args.val)):
        bank = CropBank(path, model.input_size)
        crops, z = bank.sample(args.crops, torch.Generator().manual_seed(args.seed))
        err = np.asarray(model.predict_crops(crops.numpy(), raw=True), float) - z.numpy()
        out["banks"][role] = {"path": path, "holograms": len(bank),
                              "mae_um": float(np.abs(err).mean()),
                              "rmse_um": float(np.sqrt((err ** 2).mean())),
                              "max_um": float(np.abs(err).max())}
    tr, va = out["banks"]["train"], out["banks"]["val"]
    out["val_over_train_mae"] = va["mae_um"] / tr["mae_um"]
    print(json.dumps(out))
