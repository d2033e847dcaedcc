"""napari sample data: a simulated hologram, and a short simulated stream, of the reference
set-up (:meth:`holopose.SetUp.default`, 1024 x 1024, 8-bit)."""
from __future__ import annotations

from typing import Any

__all__ = ["simulated_hologram", "simulated_stream", "SAMPLE_POSE", "STREAM_FRAMES"]

#: The pose of the sample hologram: X, Y (um), Z (um), alpha (rad).
SAMPLE_POSE = {"x_um": 55_000.0, "y_um": 61_000.0, "z_um": 60.0, "alpha_rad": 0.07}
#: Frames of the sample stream (the first of a 3-D Lissajous path of 80 frames).
STREAM_FRAMES = 16


def simulated_hologram() -> list[tuple[Any, dict[str, Any], str]]:
    """One hologram (1024 x 1024, uint8) at :data:`SAMPLE_POSE`, camera noise seed 0; its truth
    is in the layer's metadata."""
    import holopose as hp
    setup = hp.SetUp.default()
    truth = hp.Pose(**SAMPLE_POSE)
    holo = hp.simulate_hologram(setup, truth, seed=0)
    meta = {"holopose": {"kind": "hologram", "truth": truth.to_dict(), "simulated": True}}
    return [(holo, {"name": "simulated hologram", "colormap": "gray", "metadata": meta},
             "image")]


def simulated_stream() -> list[tuple[Any, dict[str, Any], str]]:
    """:data:`STREAM_FRAMES` frames (N, 1024, 1024), uint8, of a 3-D Lissajous path
    (:func:`holopose.track.trajectory.lissajous_poses` of 80 frames), noise seeds 0, 1, ...;
    the truth of each frame is in the layer's metadata."""
    import numpy as np

    import holopose as hp
    from holopose.track.sources import SimulatedSource
    from holopose.track.trajectory import lissajous_poses
    setup = hp.SetUp.default()
    poses = lissajous_poses(80)[:STREAM_FRAMES]
    frames = np.stack([f.image for f in SimulatedSource(setup, poses, seed=0)])
    meta = {"holopose": {"kind": "hologram", "simulated": True,
                         "truth": [p.to_dict() for p in poses]}}
    return [(frames, {"name": "simulated stream", "colormap": "gray", "metadata": meta},
             "image")]
