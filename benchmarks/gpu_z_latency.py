"""Z models on a CUDA GPU: host-to-device transfer, eager and CUDA-graph batch-1 latency, and
batched throughput -- the GPU half of the paper's Table 2. Runs as it is on a CUDA machine:

    python benchmarks/gpu_z_latency.py --out runs/gpu-z.json

Without CUDA it says so and exits with status 2 (``--dry-run`` runs the same code paths on the
CPU, without the CUDA-only parts, to check the script itself). The card's name is recorded
beside the numbers. Times are medians over ``--repeats`` calls, synchronised.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch


def _median_ms(fn, repeats: int, sync) -> float:
    for _ in range(5):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default="tinygedanken-1,tinygedanken-2,tinygedanken-4,"
                                        "gedankennet,mobilenet,tvit")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--dry-run", action="store_true", help="CPU only, no CUDA parts")
    args = ap.parse_args(argv)
    if not torch.cuda.is_available() and not args.dry_run:
        print("no CUDA device: this benchmark needs a GPU (use --dry-run to check the script)",
              file=sys.stderr)
        return 2
    from holopose.models.registry import ZModel, standardise_crops
    cuda = torch.cuda.is_available() and not args.dry_run
    device = "cuda" if cuda else "cpu"
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    record = {"device": torch.cuda.get_device_name() if cuda else "cpu (dry run)",
              "torch": torch.__version__, "cuda": torch.version.cuda, "rows": []}
    for arch in args.models.split(","):
        model = ZModel(arch, (-92.5, 92.5)).eval().to(device)
        size = model.input_size
        batch = args.batch if size <= 128 else max(1, args.batch // 16)
        repeats = args.repeats if size <= 128 else max(10, args.repeats // 10)
        host = torch.randint(0, 255, (1, size, size), dtype=torch.uint8)
        host_b = torch.randint(0, 255, (batch, size, size), dtype=torch.uint8)
        if cuda:
            host, host_b = host.pin_memory(), host_b.pin_memory()
        row = {"model": arch, "input": size, "batch": batch}
        with torch.inference_mode():
            row["h2d_batch1_ms"] = _median_ms(lambda: host.to(device, non_blocking=True),
                                              repeats, sync)
            row["h2d_batch_ms"] = _median_ms(lambda: host_b.to(device, non_blocking=True),
                                             max(10, repeats // 10), sync)
            x1 = standardise_crops(host.to(device))
            xb = standardise_crops(host_b.to(device))
            row["eager_batch1_ms"] = _median_ms(lambda: model.net(x1), repeats, sync)
            tb = _median_ms(lambda: model.net(xb), max(10, repeats // 10), sync)
            row["eager_throughput_per_s"] = 1e3 * batch / tb
            # Host crop in, Z out: transfer + standardise + forward + copy back.
            row["end_to_end_batch1_ms"] = _median_ms(
                lambda: model.net(standardise_crops(host.to(device, non_blocking=True))).cpu(),
                repeats, sync)
            if cuda:
                static_in = x1.clone()
                stream = torch.cuda.Stream()
                stream.wait_stream(torch.cuda.current_stream())
                with torch.cuda.stream(stream):
                    for _ in range(3):
                        model.net(static_in)
                torch.cuda.current_stream().wait_stream(stream)
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph):
                    static_out = model.net(static_in)
                row["cuda_graph_batch1_ms"] = _median_ms(graph.replay, repeats, sync)
                row["graph_output_shape"] = list(static_out.shape)
        record["rows"].append(row)
        print(json.dumps(row), flush=True)
    lines = ["| model | input | H2D batch-1 (ms) | eager batch-1 (ms) | CUDA graph batch-1 (ms) "
             "| end to end batch-1 (ms) | throughput (crops/s) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in record["rows"]:
        lines.append(f"| {r['model']} | {r['input']} | {r['h2d_batch1_ms']:.3f} | "
                     f"{r['eager_batch1_ms']:.3f} | {r.get('cuda_graph_batch1_ms', float('nan')):.3f}"
                     f" | {r['end_to_end_batch1_ms']:.3f} | {r['eager_throughput_per_s']:.0f} |")
    record["table"] = "\n".join(lines)
    print(f"device: {record['device']}\n" + record["table"])
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".part")
        tmp.write_text(json.dumps(record, indent=1))
        tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
