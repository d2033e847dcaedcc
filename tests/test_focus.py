"""Classical autofocus: criteria, refocus stacks, the right peak over +-250 um."""
import math

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.focus import CRITERIA, autofocus, refocus_stack, sharpness_curve
from holopose.focus.criteria import binary_coherence, binary_coherence_clipped


def test_binary_coherence_is_one_for_a_real_map_times_a_phase():
    g = torch.Generator().manual_seed(0)
    real = torch.rand(2, 96, 96, generator=g, dtype=torch.float64)
    field = (0.3 + 0.7j) * real.to(torch.complex128) + 2.0  # background + kappa D
    assert torch.allclose(binary_coherence(field), torch.ones(2, dtype=torch.float64))
    noisy = field + 0.3 * torch.randn(2, 96, 96, generator=g, dtype=torch.complex128)
    assert float(binary_coherence(noisy).max()) < 0.9


def test_clipped_binary_coherence_caps_a_particle_of_another_phase():
    """A two-level map (relief contrast, phase 0.6 rad) with one opaque particle (phase pi):
    the particle dominates |a|^2 and the plain ratio falls; capped at the 90th percentile of
    |a|, it counts as much as the strongest dot pixels. Still exactly one for the map alone,
    and a cap at the largest |a| is the plain criterion."""
    g = torch.Generator().manual_seed(1)
    dots = (torch.rand(1, 96, 96, generator=g) > 0.5).to(torch.complex128)
    clean = 1.0 + 0.27 * complex(math.cos(0.6), math.sin(0.6)) * dots
    dusty = clean.clone()
    dusty[:, 40:54, 40:54] = 0.0
    assert torch.allclose(binary_coherence_clipped(clean), torch.ones(1, dtype=torch.float64))
    plain, capped = float(binary_coherence(dusty)), float(binary_coherence_clipped(dusty))
    assert plain < 0.9 and capped > plain + 0.05
    assert torch.allclose(binary_coherence(dusty, clip_quantile=1.0), binary_coherence(dusty))
    with pytest.raises(ValueError, match="clip_quantile"):
        binary_coherence(dusty, clip_quantile=0.0)


def test_autofocus_is_not_pulled_by_dust_on_relief_dots():
    """Dust on relief dots, the set-up known (the one that simulated the frame): the plain
    criterion's refinement puts the focus 0.77 um below the Talbot Z, the clipped one, the
    default, within a third of a micron of it (this frame holds one large particle)."""
    import dataclasses
    from holopose.optics.setup import Aberrations
    from holopose.pattern.lobes import LobeMeter
    from holopose.simulate import with_effects
    base = hp.SetUp.default()
    inst = with_effects(base, ["envelope", "dust"]).replace(
        aberrations=Aberrations(spherical_rad=1.0, astigmatism_rad=0.6,
                                astigmatism_angle_rad=0.5236),
        pattern=dataclasses.replace(base.pattern, dot_size_um=4.77, dot_amplitude=0.87,
                                    dot_height_um=0.25 / base.phase_per_height,
                                    edge_width_um=0.0865))
    pose = hp.Pose(x_um=22976.7, y_um=108449.6, z_um=110.0, alpha_rad=-1.6134,
                   beta_rad=-0.000696, gamma_rad=0.000192)
    holo = hp.simulate_hologram(inst, pose, seed=1)
    z_talbot = LobeMeter(inst, tuple(holo.shape)).measure(holo, z_prior_um=110.0).z_um
    assert abs(z_talbot - 110.0) < 0.2
    near = (z_talbot - 10.0, z_talbot + 10.0)
    plain = autofocus(holo, inst, z_range_um=near, refine_criterion="binary-coherence").z_um
    robust = autofocus(holo, inst, z_range_um=near).z_um
    assert plain - z_talbot < -0.6
    assert abs(robust - z_talbot) < 0.35
    with pytest.raises(ValueError, match="unknown criterion"):
        autofocus(holo, inst, z_range_um=near, refine_criterion="sharpest")


@pytest.mark.parametrize("name", list(CRITERIA))
def test_every_criterion_returns_one_score_per_plane(name):
    stack = torch.randn(3, 40, 40, dtype=torch.complex64)
    out = CRITERIA[name](stack)
    assert out.shape == (3,) and bool(torch.isfinite(out).all())


@pytest.fixture(scope="module")
def frame():
    setup = hp.SetUp.default().replace(shape=(512, 512))
    pose = hp.Pose(x_um=52_000.0, y_um=47_000.0, z_um=101.3, alpha_rad=0.04,
                   beta_rad=0.0015, gamma_rad=-0.001)
    return setup, pose, hp.simulate_hologram(setup, pose, seed=4)


def test_refocus_stack_matches_propagate(frame):
    setup, pose, holo = frame
    field = hp.demodulate(holo, setup, crop=216)
    stack = refocus_stack(field, [0.0, 50.0], setup, roi=(10, 20, 100, 90))
    single = hp.propagate(field, 50.0, setup).values[10:110, 20:110]
    assert stack.shape == (2, 100, 90)
    assert torch.allclose(stack[1], single, atol=1e-4)
    with pytest.raises(ValueError, match="roi"):
        refocus_stack(field, [0.0], setup, roi=(200, 0, 100, 100))


def test_autofocus_finds_the_true_focus_not_a_talbot_image(frame):
    setup, pose, holo = frame
    result = autofocus(holo, setup, z_range_um=(-250.0, 250.0))
    assert abs(result.z_um - pose.z_um) < 0.2
    # The sweep shows the self-image about one Talbot length away, and it scores lower.
    zs, sc = result.sweep_z_um, result.sweep_scores
    revival = (zs > pose.z_um - 260) & (zs < pose.z_um - 200)
    assert sc[revival].max() < 0.9 * sc.max()
    near = np.abs(zs - pose.z_um) < 10
    assert sc[near].max() == sc.max()


def test_autofocus_with_other_criteria(frame):
    setup, pose, holo = frame
    for name in ("gradient-tamura", "gradient-gini"):
        res = autofocus(holo, setup, z_range_um=(pose.z_um - 40, pose.z_um + 40), criterion=name)
        assert abs(res.z_um - pose.z_um) < 0.5


def test_autofocus_bad_input(frame):
    setup, _, holo = frame
    with pytest.raises(ValueError, match="z_range_um"):
        autofocus(holo, setup, z_range_um=(10.0, -10.0))
    with pytest.raises(ValueError, match="unknown criterion"):
        autofocus(holo, setup, criterion="sharpest")
    with pytest.raises(ValueError, match="constant"):
        autofocus(np.zeros((512, 512)), setup)


def test_sharpness_curve_peaks_at_focus(frame):
    setup, pose, holo = frame
    field = hp.demodulate(holo, setup, crop=216)
    zs = pose.z_um + np.array([-6.0, -3.0, 0.0, 3.0, 6.0])
    curve = sharpness_curve(field, zs, setup)
    assert int(np.argmax(curve)) == 2
    assert math.isfinite(float(curve.sum()))
