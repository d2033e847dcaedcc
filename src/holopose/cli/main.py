"""`holopose` command line: info, reconstruct, simulate, merge, focus, decode, pose, track,
report, train, evaluate, export, demo, bench.

The commands live in modules by what they work on (:mod:`~holopose.cli.frames`,
:mod:`~holopose.cli.data`, :mod:`~holopose.cli.measure`, :mod:`~holopose.cli.models`,
:mod:`~holopose.cli.streams`, :mod:`~holopose.cli.bench`); this module makes the one group,
:data:`cli`, that holds them all, and :func:`main`, the console script.
"""
from __future__ import annotations

import click

from holopose import __version__
# Every command stays importable from here, where it was defined before the split.
from holopose.cli.bench import (bench, bench_pipeline_cmd, bench_simulate_cmd, bench_xy_cmd,
                                bench_z_cmd)
from holopose.cli.data import merge, simulate
from holopose.cli.frames import info, reconstruct
from holopose.cli.measure import calibrate, decode, focus, pose, twin
from holopose.cli.models import adapt, calibrate_z, evaluate, export, train, train_xy_cmd
from holopose.cli.streams import demo, report, track


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="holopose")
def cli() -> None:
    """holopose: 3D pose of a megarena pattern from off-axis digital holograms.

    Lengths are object-space micrometres, angles radians. Every command takes --setup
    FILE.toml (default: the 10x reference set-up) and --json for machine-readable output.
    """


for _command in (info, reconstruct, simulate, merge, focus, decode, calibrate, twin, pose, train,
                 train_xy_cmd, evaluate, calibrate_z, adapt, export, track, report, demo, bench):
    cli.add_command(_command)
del _command


def main() -> None:
    cli()


if __name__ == "__main__":
    main()
