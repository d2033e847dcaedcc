"""What the folded forward of the spectral networks gains, variant against variant.

    python benchmarks/folded_forward.py --arch tinygedanken-1 --batch 16 --steps 40 --threads 2

**Inference**: batch-1 latency (inference mode) of ``GedankenRegressor.reference_forward`` (the
network module by module) against ``forward`` (biases on DC modes, pooling before the last 1x1
convolutions, in-place products, cached weight-only terms), ``--calls`` calls each, interleaved.

**Training**: one step is a forward on a (B, 1, S, S) batch, the log-cosh loss, the backward
pass and Adam (weight decay 1e-4). The variants run interleaved in one process (step k of every
variant, then step k + 1), so that a shared, noisy machine slows them alike:

- ``as drawn``: the network module by module (``GedankenRegressor.reference_forward``) and the
  per-tensor Adam;
- ``folded``: ``forward`` (biases on DC modes, pooling before the last 1x1 convolutions),
  per-tensor Adam;
- ``folded + fused Adam``: what ``holopose train`` runs.

With ``--against REV`` (a git revision), the network code of that revision
(``src/holopose/models/gedanken.py`` at REV, same weights) joins both comparisons as a variant,
to measure a change against what it replaced in one process.

Prints the median step time and crops/s of each, and their ratio to the first.
"""
from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from _records import interleaved


def _table(times: dict[str, list[float]], title: str, columns: str, cells) -> None:
    """Print a Markdown table of median times, with the speed-up over the first entry."""
    first = statistics.median(next(iter(times.values())))
    print(title)
    n = columns.count("|") + 2
    print(f"| {columns} | speed-up |\n" + "| --- " * n + "|")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| {name} | {cells(med)} | {first / med:.2f}x |")


def _network_at(rev: str, arch: str, like: torch.nn.Module) -> torch.nn.Module:
    """The ``arch`` network built by gedanken.py as it was at git revision ``rev``, holding
    ``like``'s weights."""
    from holopose.models.registry import ARCHITECTURES
    root = Path(__file__).resolve().parents[1]
    source = subprocess.run(["git", "show", f"{rev}:src/holopose/models/gedanken.py"], cwd=root,
                            check=True, capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"gedanken_{rev.replace('/', '_')}.py"
        path.write_text(source)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    cfg = dict(ARCHITECTURES[arch])
    cfg.pop("kind")
    net = module.GedankenRegressor(**cfg)
    net.load_state_dict(like.state_dict())
    return net


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arch", default="tinygedanken-1")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--calls", type=int, default=1000, help="batch-1 calls per variant")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    ap.add_argument("--against", default=None, metavar="REV",
                    help="also time gedanken.py as it was at this git revision")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from holopose.models.registry import ARCHITECTURES, build_network
    from holopose.models.train import log_cosh
    if ARCHITECTURES[args.arch]["kind"] != "gedanken":
        raise SystemExit(f"{args.arch} is not a spectral (Gedanken) network")
    size = int(ARCHITECTURES[args.arch]["size"])
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(args.batch, 1, size, size, generator=gen)
    target = 0.5 * torch.randn(args.batch, generator=gen)

    net = build_network(args.arch).eval()
    one = x[:1]
    forwards = {"as drawn": net.reference_forward, "folded": net}
    if args.against:
        forwards[f"at {args.against}"] = _network_at(args.against, args.arch, net).eval()
    with torch.inference_mode():
        lat = interleaved({name: (lambda f=fwd: f(one)) for name, fwd in forwards.items()},
                           args.calls, warmup=20)
    _table(lat, f"{args.arch}, batch 1, {torch.get_num_threads()} threads, {args.calls} calls "
                f"each (median):", "forward | batch-1 latency (ms)", lambda med: f"{1e3 * med:.2f}")
    print()

    variants = {}
    kinds = [("as drawn", False, False), ("folded", True, False),
             ("folded + fused Adam", True, True)]
    if args.against:
        kinds.append((f"at {args.against}", None, False))
    for name, folded, fused in kinds:
        torch.manual_seed(1)
        net = build_network(args.arch).train()
        if folded is None:
            net = _network_at(args.against, args.arch, net).train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-4, weight_decay=1e-4, fused=fused)
        variants[name] = (net, net.reference_forward if folded is False else net, opt)

    def step(net, fwd, opt) -> None:
        loss = log_cosh(fwd(x) - target).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    times = interleaved({name: (lambda v=v: step(*v)) for name, v in variants.items()},
                         args.steps, warmup=args.warmup)
    _table(times, f"{args.arch}, batch {args.batch}, {torch.get_num_threads()} threads, "
                  f"{args.steps} steps each (median):", "variant | step (ms) | crops/s",
           lambda med: f"{1e3 * med:.1f} | {args.batch / med:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
