"""How much batch statistics move a Z model's predictions: the function training optimises
(BatchNorm in training mode, normalising each batch by its own statistics) against the one
inference runs (BatchNorm in eval mode, population statistics).

    python benchmarks/batchnorm_noise.py MODEL TRAIN.h5 [--crops 512] [--batch 16] [--seed 5]

Draws ``--crops`` random crops from the bank, predicts them with the network alone (no
calibration) in eval mode, and again in batches of ``--batch`` in training mode (on a copy, so
no statistic of the model changes), and prints one JSON record: the MAE of each against the
labels and the RMS of their difference. A difference comparable to the error means the
training loss is dominated by batch-statistics noise rather than by the network's own error
(see ``holopose train --freeze-batchnorm``).
"""
import argparse
import copy
import json

import torch

import holopose as hp
from holopose.models.registry import standardise_crops
from holopose.models.train import CropBank

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("train")
    ap.add_argument("--crops", type=int, default=512)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = hp.load_model(args.model)
    bank = CropBank(args.train, model.input_size)
    crops, z = bank.sample(args.crops, torch.Generator().manual_seed(args.seed))
    x = standardise_crops(crops)
    batch_mode = copy.deepcopy(model)
    batch_mode.train()
    with torch.no_grad():
        eval_z = model.to_um(model.net(x))
        train_z = torch.cat([batch_mode.to_um(batch_mode.net(x[i:i + args.batch]))
                             for i in range(0, len(x), args.batch)])
    print(json.dumps({"model": args.model, "crops": args.crops, "batch": args.batch,
                      "seed": args.seed,
                      "eval_mode_mae_um": float((eval_z - z).abs().mean()),
                      "train_mode_mae_um": float((train_z - z).abs().mean()),
                      "difference_rms_um": float((train_z - eval_z).pow(2).mean().sqrt())}))
