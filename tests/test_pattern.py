"""The megarena code and the renderer: code properties, layout rule, label meaning."""
import math

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.pattern import (code_stream, dot_grid, dot_present, render_dots,
                              render_reflectance, site_index, site_position_um, site_sequence,
                              sites_per_axis)


@pytest.mark.parametrize("n", range(4, 13))
def test_code_stream_is_an_unrolled_m_sequence(n):
    c = code_stream(n)
    assert len(c) == 2 ** n + n - 2
    assert c[:n].tolist() == [1] * n
    words = np.zeros(len(c) - n + 1, dtype=np.int64)
    for k in range(n):
        words = words * 2 + c[k:len(c) - n + 1 + k]
    assert sorted(words.tolist()) == list(range(1, 2 ** n))   # each non-zero word once
    assert sites_per_axis(n) == 3 * (2 ** n + n - 2)


def test_known_sequences():
    assert "".join(map(str, site_sequence(4))) == \
        "111111111111101111101111111101101111101101101111111111"
    c12 = code_stream(12)
    assert len(c12) == 4106 and int(c12.sum()) == 2059 and sites_per_axis(12) == 12318
    assert len(code_stream(8)) == 262 and sites_per_axis(8) == 786
    assert sites_per_axis(10) == 3096


def test_dot_rule():
    s = site_sequence(8)
    grid = dot_grid(8)
    assert grid.shape == (786, 786)
    assert np.array_equal(grid, grid.T)                         # symmetric about the diagonal
    i, j = np.meshgrid(np.arange(786), np.arange(786), indexing="xy")
    expected = (s[i] == 1) & (s[j] == 1) & ~((i % 3 == 0) & (j % 3 == 0))
    assert np.array_equal(grid, expected)
    assert grid[2::3, :][:, 2::3].all()                         # full lines cross: all dots
    assert not grid[0::3, :][:, 0::3].any()                     # the (3a, 3b) holes
    zero_bits = np.flatnonzero(code_stream(8) == 0)
    assert not grid[:, 3 * zero_bits + 1].any()                 # a 0 bit removes the column
    assert not dot_present(-1, 5, 8) and not dot_present(786, 5, 8)


def test_index_position_mapping():
    assert site_position_um(7, 9.0) == pytest.approx(63.0)
    assert int(site_index(63.0 + 4.4, 9.0)) == 7 and int(site_index(63.0 - 4.4, 9.0)) == 7
    k = np.arange(0, 12318, 97)
    assert np.array_equal(site_index(site_position_um(k, 9.0), 9.0), k)


PS = hp.PatternSpec()
PIX = 0.6107


def dots_at(pose, shape=(64, 64)):
    return render_dots(PS, pose, shape=shape, pixel_um=PIX, band_cpp=None)


def test_pose_label_meaning_position():
    i = j = 3 * 1500 + 2                     # full lines: this site always carries a dot
    on = dots_at(hp.Pose(x_um=i * 9.0, y_um=j * 9.0))
    off = dots_at(hp.Pose(x_um=(i + 0.5) * 9.0, y_um=j * 9.0))
    # band-limited to the Nyquist square: about 0.93 at a dot centre (Gibbs), ~0 between
    assert float(on[32, 32]) > 0.85 and float(off[32, 32]) < 0.1
    hole = dots_at(hp.Pose(x_um=3 * 1500 * 9.0, y_um=3 * 1500 * 9.0))   # site (3a, 3b)
    assert float(hole[32, 32]) < 0.05


def test_pose_label_meaning_angle():
    # Site (i + 1, j) appears at camera offset Rot(alpha) (P, 0) from the centre.
    i = j = 3 * 1500 + 2
    alpha = 0.3
    d = dots_at(hp.Pose(x_um=i * 9.0, y_um=j * 9.0, alpha_rad=alpha), shape=(96, 96))
    c = 48
    dx, dy = 9.0 * math.cos(alpha) / PIX, 9.0 * math.sin(alpha) / PIX
    assert float(d[round(c + dy), round(c + dx)]) > 0.9         # +y is down: rows grow
    assert float(d[round(c - dy), round(c + dx)]) < 0.1         # not the mirrored position


def test_analytic_rendering_is_exact_and_supersampling_converges():
    pose = hp.Pose(x_um=40_000.3, y_um=51_000.7, alpha_rad=0.07)
    shape, band = (256, 256), 0.25
    exact = render_dots(PS, pose, shape=shape, pixel_um=PIX, band_cpp=band)
    inner = (slice(64, 192), slice(64, 192))
    errs = []
    for factor in (2, 4, 8):
        ss = render_dots(PS, pose, shape=shape, pixel_um=PIX, band_cpp=band,
                         method="supersample", supersample=factor)
        errs.append(float((ss - exact)[inner].norm() / exact[inner].norm()))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.01
    # exact dot count: the DC term equals (number of dots in the cell) x area / pixel^2
    full = render_dots(PS, pose, shape=(96, 96), pixel_um=PIX, band_cpp=None)
    xs = (np.arange(96) - 48) * PIX
    lo, hi = xs[0] - PIX / 2, xs[-1] + PIX / 2
    ii, jj = np.meshgrid(np.arange(4400, 4500), np.arange(5620, 5720))
    ca, sa = math.cos(pose.alpha_rad), math.sin(pose.alpha_rad)
    qx, qy = ii * 9.0 - pose.x_um, jj * 9.0 - pose.y_um
    cx, cy = ca * qx - sa * qy, sa * qx + ca * qy
    n = ((cx >= lo) & (cx <= hi) & (cy >= lo) & (cy <= hi) & dot_present(ii, jj, 12)).sum()
    assert float(full.sum()) == pytest.approx(n * 4.5 ** 2 / PIX ** 2, rel=1e-4)


def test_a_tilted_render_is_the_foreshortened_pattern():
    """A tilted target (beta, gamma) is rendered seen orthographically: camera = M^-1 Rot(alpha)
    (pattern - (X, Y)), M the symmetric root of I + t t^T. The analytic render and the
    supersampled one agree; the surface length that a camera step d spans is
    sqrt(|d|^2 + (t . d)^2); and the lattice frequencies are M Rot(alpha) e / P."""
    from holopose.pattern.frame import camera_matrix, camera_to_pattern, surface_metric_root
    pose = hp.Pose(x_um=40_000.3, y_um=51_000.7, alpha_rad=0.7, beta_rad=0.3, gamma_rad=-0.2)
    t = np.array([math.tan(0.3), math.tan(-0.2)])
    m = surface_metric_root(0.3, -0.2)
    assert np.allclose(m @ m, np.eye(2) + np.outer(t, t)) and np.allclose(m, m.T)
    d = np.array([3.0, -5.0])
    xp, yp = camera_to_pattern(pose, np.array([d[0], 0.0]), np.array([d[1], 0.0]))
    assert math.hypot(xp[0] - xp[1], yp[0] - yp[1]) == pytest.approx(
        math.sqrt(d @ d + (t @ d) ** 2), rel=1e-12)
    shape, band = (256, 256), 0.25
    exact = render_dots(PS, pose, shape=shape, pixel_um=PIX, band_cpp=band)
    ss = render_dots(PS, pose, shape=shape, pixel_um=PIX, band_cpp=band, method="supersample",
                     supersample=8)
    inner = (slice(64, 192), slice(64, 192))
    assert float((ss - exact)[inner].norm() / exact[inner].norm()) < 0.015
    # The lattice the decoder's spectral fit sees: the frequencies of pattern x and y.
    from holopose.pattern.lattice import measure_lattice
    big = render_dots(PS, pose, shape=(512, 512), pixel_um=PIX, band_cpp=0.3)
    lat = measure_lattice(big - big.mean(), max_tilt_rad=0.45)
    assert lat.found, lat.reason
    a_inv_t = np.linalg.inv(camera_matrix(pose)).T * PIX / 9.0      # cycles/px
    expected = [a_inv_t[:, 0], a_inv_t[:, 1]]
    for g in lat.g:
        err = min(np.hypot(*(np.array(g) - s * e)) for e in expected for s in (1, -1))
        assert err < 1e-5


def test_reflectance_values_and_tilt():
    pose = hp.Pose(x_um=(3 * 1500 + 2) * 9.0, y_um=(3 * 1500 + 2) * 9.0)
    r = render_reflectance(PS, pose, shape=(64, 64), pixel_um=PIX, wavelength_um=0.675)
    dot = complex(r[32, 32])
    expected = PS.dot_amplitude * np.exp(1j * 4 * np.pi * PS.dot_height_um / 0.675)
    assert abs(dot - expected) < 0.1
    bg = render_reflectance(PS, pose.replace(x_um=pose.x_um + 4.5), shape=(64, 64),
                            pixel_um=PIX, wavelength_um=0.675)
    assert abs(complex(bg[32, 32]) - 1) < 0.05
    tilted = render_reflectance(PS, pose.replace(beta_rad=0.002), shape=(64, 64), pixel_um=PIX,
                                wavelength_um=0.675)
    ratio = (tilted / r)[32]
    slope = float(torch.diff(torch.angle(ratio)).mean()) / PIX
    assert slope == pytest.approx(4 * math.pi / 0.675 * math.tan(0.002), rel=1e-3)


def test_disc_dots_and_bad_method():
    disc = hp.PatternSpec(dot_shape="disc")
    pose = hp.Pose(x_um=(3 * 1500 + 2) * 9.0, y_um=(3 * 1500 + 2) * 9.0)
    d = render_dots(disc, pose, shape=(64, 64), pixel_um=PIX, band_cpp=None)
    assert float(d[32, 32]) > 0.85
    assert float(d.sum()) < float(render_dots(PS, pose, shape=(64, 64), pixel_um=PIX,
                                              band_cpp=None).sum())
    with pytest.raises(ValueError, match="method"):
        render_dots(PS, pose, shape=(64, 64), pixel_um=PIX, method="raytrace")
